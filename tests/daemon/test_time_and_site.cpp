// The pose at a given time, snapshots at rest, the site origin and resuming
// after a restart: the pure parts (history, state files) directly, the rest
// through a real vodomd on real sockets and a real file system.
#include <gtest/gtest.h>

#include <unistd.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>

#include "core/metrics.h"
#include "daemon/history.h"
#include "daemon/journal.h"
#include "daemon/pipeline.h"
#include "daemon/state.h"
#include "drivers/recorded.h"
#include "drivers/synthetic.h"
#include "tests/daemon/daemon_harness.h"
#include "tests/support/test_support.h"

namespace vodom {
namespace {
namespace fs = std::filesystem;
using nlohmann::json;

using test::pose_of;

std::string matrix_text(const Pose& T) { return pose_json(T).dump(); }

PoseSample sample(std::int64_t frame, double x, TrackingState state = TrackingState::tracking) {
  PoseSample s;
  s.frame = frame;
  s.t_source_ns = frame * 50'000'000;           // 20 Hz
  s.t_monotonic_ns = 1'000'000'000 + frame * 50'000'000 + 7;
  s.t_wall_ns = 1'700'000'000'000'000'000 + frame * 50'000'000 + 11;
  s.tracking = state;
  s.epoch = 1;
  s.T_origin_cam = test::make_pose({0, 0.1 * x, 0}, {x, 0, 0});
  s.T_scanner = s.T_origin_cam;
  return s;
}

TEST(PoseHistory, InterpolatesBetweenTheTwoFramesAroundATimeOnEachClock) {
  PoseHistory history(600);
  for (int k = 0; k < 10; ++k) history.add(sample(k, 0.1 * k));
  for (TimeBase base : {TimeBase::source, TimeBase::monotonic, TimeBase::wall}) {
    const std::int64_t t = stamp(sample(3, 0), base) + 20'000'000;  // 0.4 of the way to frame 4
    const auto found = history.at(base, t);
    ASSERT_TRUE(std::holds_alternative<InterpolatedPose>(found)) << std::get<HistoryMiss>(found).message;
    const InterpolatedPose& p = std::get<InterpolatedPose>(found);
    EXPECT_EQ(p.before.frame, 3);
    EXPECT_EQ(p.after.frame, 4);
    EXPECT_NEAR(p.alpha, 0.4, 1e-12);
    const Pose expected = test::make_pose({0, 0.1 * 0.34, 0}, {0.34, 0, 0});  // linear and SLERP about one axis
    EXPECT_LT((p.T_origin_cam.matrix() - expected.matrix()).cwiseAbs().maxCoeff(), 1e-12) << to_string(base);
  }
  // A frame's own time gives that frame.
  const auto exact = std::get<InterpolatedPose>(history.at(TimeBase::source, 5 * 50'000'000));
  EXPECT_EQ(exact.before.frame, 5);
  EXPECT_EQ(exact.after.frame, 5);
  EXPECT_LT((exact.T_origin_cam.matrix() - sample(5, 0.5).T_origin_cam.matrix()).norm(), 1e-15);
}

TEST(PoseHistory, NamesWhyATimeHasNoPose) {
  PoseHistory history(600);
  for (int k = 0; k < 10; ++k)
    history.add(sample(k, 0.1 * k, k == 6 ? TrackingState::lost : TrackingState::tracking));
  auto miss = [&](std::int64_t t) {
    const auto found = history.at(TimeBase::source, t);
    return std::holds_alternative<HistoryMiss>(found) ? std::get<HistoryMiss>(found).code : "found";
  };
  EXPECT_EQ(miss(-1), "out_of_history");
  EXPECT_EQ(miss(9 * 50'000'000 + 1), "out_of_history");
  EXPECT_EQ(miss(5 * 50'000'000 + 10), "not_tracking");  // frame 6 is lost
  EXPECT_EQ(miss(6 * 50'000'000), "not_tracking");
  EXPECT_EQ(miss(6 * 50'000'000 + 10), "not_tracking");
  EXPECT_EQ(miss(7 * 50'000'000 + 10), "found");

  PoseHistory gaps(600);
  for (int k = 0; k < 6; ++k) {
    PoseSample s = sample(k, 0.1 * k);
    if (k >= 3) s.epoch = 2;                 // a reset before frame 3
    s.segment_start = k == 5;                // a gap before frame 5
    gaps.add(s);
  }
  EXPECT_EQ(std::get<HistoryMiss>(gaps.at(TimeBase::source, 2 * 50'000'000 + 5)).code, "reset");
  EXPECT_EQ(std::get<HistoryMiss>(gaps.at(TimeBase::source, 4 * 50'000'000 + 5)).code, "not_tracking");
  EXPECT_EQ(std::get<InterpolatedPose>(gaps.at(TimeBase::source, 3 * 50'000'000 + 5)).before.epoch, 2);
}

TEST(PoseHistory, KeepsItsSpanOnly) {
  PoseHistory history(1.0);  // one second: 21 samples at 20 Hz
  for (int k = 0; k < 100; ++k) history.add(sample(k, 0.0));
  EXPECT_EQ(history.samples().size(), 21u);
  EXPECT_EQ(history.samples().front().frame, 79);
}

// A frame that makes a keyframe is published when tracked and again when
// its keyframe work is done: the second replaces the first, and a frame of
// another number or origin is added as usual.
TEST(PoseHistory, AFrameMeasuredAgainReplacesItsFirstSample) {
  PoseHistory history(600);
  for (int k = 0; k < 5; ++k) history.add(sample(k, 0.1 * k));
  history.replace_newest(sample(4, 0.45));
  ASSERT_EQ(history.samples().size(), 5u);
  EXPECT_NEAR(history.samples().back().T_origin_cam.translation().x(), 0.45, 1e-12);
  const auto exact = std::get<InterpolatedPose>(history.at(TimeBase::source, 4 * 50'000'000));
  EXPECT_NEAR(exact.T_origin_cam.translation().x(), 0.45, 1e-12);
  history.replace_newest(sample(5, 0.5));  // not the newest's frame: added
  EXPECT_EQ(history.samples().size(), 6u);
  PoseSample other = sample(5, 0.0);
  other.epoch = 2;  // after a reset: not the same sample
  history.replace_newest(other);
  EXPECT_EQ(history.samples().size(), 7u);
}

// The same frame's jump, published again once its keyframe work has
// adjusted it, is counted once and holds its final size (a `watch` tick
// between the two has told the first).
TEST(LatestJumps, AJumpMeasuredAgainIsCountedOnce) {
  const Pose jump = test::make_pose({0, 0, 0}, {0.010, 0, 0});
  const Pose adjusted = test::make_pose({0, 0, 0}, {0.012, 0, 0});
  const Latest::Jumps none;
  const Latest::Jumps first = none.after(true, 30, jump);
  EXPECT_EQ(first.count, 1);
  EXPECT_NEAR(first.mm, 10.0, 1e-9);
  const Latest::Jumps again = first.after(true, 30, adjusted, true);
  EXPECT_EQ(again.count, 1);
  EXPECT_EQ(again.frame, 30);
  EXPECT_NEAR(again.mm, 12.0, 1e-9);
  // A jump of its own on a later frame, or the same frame number in a new
  // pass of a replay (not `again`), counts.
  EXPECT_EQ(again.after(true, 31, jump, true).count, 2);
  EXPECT_EQ(again.after(true, 30, jump).count, 2);
  EXPECT_EQ(again.after(false, 31, jump).count, 1);
}

TEST(FrameRate, FramesThatComeUnevenlyAreCountedAtTheirRate) {
  // 60 Hz on average, in pairs 1 ms apart (a worker taking two queued
  // frames at once): 120 frames in 2 s read 60 fps, not the mean of the
  // rates (1 000 and 31 fps, about 500).
  FrameRate rate;
  EXPECT_EQ(rate.fps(), 0.0);
  std::int64_t t = 1'000'000'000;
  for (int i = 0; i < 120; ++i) {
    rate.add(t);
    t += i % 2 == 0 ? 1'000'000 : 32'333'333;
  }
  EXPECT_NEAR(rate.fps(), 60.0, 60.0 * 0.1);
  // Even frames read their rate exactly, and a time that does not move on
  // (a repeated stamp) changes nothing.
  FrameRate even;
  for (int i = 0; i < 50; ++i) even.add(1'000'000'000 + i * 25'000'000LL);
  even.add(even.last_ns());
  EXPECT_NEAR(even.fps(), 40.0, 1e-9);
}

TEST(MeanPose, AveragesStillFramesAndMeasuresTheirSpread) {
  std::vector<PoseSample> still;
  for (int k = 0; k < 5; ++k) {
    PoseSample s = sample(k, 0.0);
    s.T_scanner = s.T_origin_cam = test::make_pose({0, 0, 0.001 * (k - 2)}, {0.001 * (k - 2), 0, 0});
    still.push_back(s);
  }
  const MeanPose m = mean_pose(still);
  ASSERT_TRUE(m.usable);
  EXPECT_EQ(m.frames, 5);
  EXPECT_LT(m.T_scanner.translation().norm(), 1e-12);
  EXPECT_LT(rotation_angle_deg(m.T_scanner.linear()), 1e-9);
  EXPECT_NEAR(m.spread_mm, 2.0, 1e-9);
  EXPECT_NEAR(m.spread_deg, 0.002 * 180 / M_PI, 1e-6);
  still[2].tracking = TrackingState::lost;
  EXPECT_FALSE(mean_pose(still).usable);
  still[2].tracking = TrackingState::tracking;
  still[3].epoch = 2;
  EXPECT_FALSE(mean_pose(still).usable);
  EXPECT_FALSE(mean_pose({}).usable);
}

TEST(StartState, ResumesARecentHeldPoseAndDropsAnOldSiteOrigin) {
  test::TempDir dir;
  const std::string d = dir.path().string();
  const Pose held = test::make_pose({0.1, 0.2, 0.3}, {1.0, 2.0, 3.0});
  const Pose site = test::make_pose({0.0, 0.5, 0.0}, {100.0, 200.0, 10.0});

  // Nothing saved: a new epoch after the journal's.
  StartState fresh = decide_start(d, 4, 60, 1000.0);
  EXPECT_EQ(fresh.epoch, 5);
  EXPECT_FALSE(fresh.pose);

  save_held_pose(d, {7, 123, 1000.0, held});
  save_site_origin(d, {7, site, 100, 990.0});
  StartState soon = decide_start(d, 4, 60, 1030.0);
  EXPECT_EQ(soon.epoch, 7);
  ASSERT_TRUE(soon.pose);
  EXPECT_LT((soon.pose->matrix() - held.matrix()).norm(), 1e-12);
  ASSERT_TRUE(soon.site);
  EXPECT_LT((soon.site->T_site_origin.matrix() - site.matrix()).norm(), 1e-12);
  EXPECT_TRUE(fs::exists(dir.path() / "site_origin.json"));

  // Too late to resume: a new epoch, and the site origin no longer holds.
  StartState late = decide_start(d, 4, 60, 1100.0);
  EXPECT_EQ(late.epoch, 8);
  EXPECT_FALSE(late.pose);
  EXPECT_FALSE(late.site);
  EXPECT_FALSE(fs::exists(dir.path() / "site_origin.json"));

  // A held pose older than the journal's newest epoch is not resumed either.
  EXPECT_EQ(decide_start(d, 9, 60, 1001.0).epoch, 10);

  // A broken file is ignored, and said.
  std::ofstream(dir.path() / "held_pose.json") << "{\"epoch\": 7, \"frame\":";
  StartState broken = decide_start(d, 4, 60, 1001.0);
  EXPECT_EQ(broken.epoch, 5);
  ASSERT_FALSE(broken.notes.empty());
  EXPECT_NE(broken.notes.front().find("held_pose.json"), std::string::npos) << broken.notes.front();
}

TEST(StateFiles, AFullDiskKeepsTheOldContent) {
  test::TempDir dir;
  const test::SmallDisk disk((dir.path() / "full").string(), "16k");
  if (!disk.mounted()) GTEST_SKIP() << "needs root to mount a small tmpfs (a real full disk)";
  const fs::path mount = dir.path() / "full";
  const std::string d = mount.string();
  save_site_origin(d, {3, test::make_pose({0.1, 0, 0}, {1, 2, 3}), 10, 5.0});
  {
    std::ofstream filler(mount / "filler", std::ios::binary);
    const std::string block(1024, 'x');
    for (int i = 0; i < 64 && filler; ++i) filler << block << std::flush;
  }
  try {
    replace_state_file(d + "/site_origin.json", std::string(8192, ' ') + "{}", true);
    ADD_FAILURE() << "8 KiB written to a full disk";
  } catch (const JournalError& e) {
    EXPECT_NE(std::string(e.what()).find("not replaced"), std::string::npos) << e.what();
  }
  std::vector<std::string> warnings;
  const auto kept = load_site_origin(d, warnings);
  ASSERT_TRUE(kept) << (warnings.empty() ? "" : warnings.front());
  EXPECT_EQ(kept->frame, 10);
  EXPECT_FALSE(fs::exists(mount / "site_origin.json.new"));
}

// A sequence of `frames` frames of `scenario` at 320x256 and `fps`, written to `dir`.
synth::SynthOptions options_at(const std::string& scenario, int frames, double fps) {
  synth::SynthOptions o = test::small_options(scenario, frames);
  o.fps = fps;
  return o;
}

TEST(Vodomd, PoseAtATimeIsTheTruthBetweenFrames) {
  test::TempDir dir;
  const std::string seq = (dir.path() / "line").string();
  const synth::SynthOptions options = options_at("line", 90, 30.0);
  synth::SyntheticSource source(options);
  synth::write_sequence(source, seq);
  const Pose world_first = source.T_world_rect(0.0);
  auto truth = [&](double frame) { return world_first.inverse() * source.T_world_rect(frame); };

  test::Daemon daemon((dir.path() / "state").string(), {"--source", seq, "--realtime"});
  ASSERT_TRUE(daemon.ready()) << "see " << daemon.log_path();
  test::LineClient c(daemon.unix_socket());
  c.read_json();
  const json last = test::wait_for_pose(c, [](const json& p) { return p["frame"].get<int>() >= 89; }, 30);
  ASSERT_EQ(last["frame"], 89) << last.dump();

  auto at = [&](const std::string& base, double t) {
    char request[128];
    std::snprintf(request, sizeof request, R"({"cmd":"pose","%s":%.9f})", base.c_str(), t);
    return c.request(request);
  };
  double worst_mm = 0, worst_clock_mm = 0, path_mm = 0;
  int checked = 0;
  for (int k = 5; k < 88; k += 7) {
    const json a = at("t_source", k / 30.0), b = at("t_source", (k + 1) / 30.0);
    ASSERT_TRUE(a["ok"].get<bool>() && b["ok"].get<bool>()) << a.dump() << b.dump();
    EXPECT_EQ(a["interpolated"]["from"]["frame"], k);
    EXPECT_EQ(a["interpolated"]["alpha"], 0.0);
    for (double alpha : {0.25, 0.5, 0.8}) {
      const json p = at("t_source", (k + alpha) / 30.0);
      ASSERT_TRUE(p["ok"].get<bool>()) << p.dump();
      EXPECT_EQ(p["interpolated"]["from"]["frame"], k);
      EXPECT_EQ(p["interpolated"]["to"]["frame"], k + 1);
      EXPECT_NEAR(p["interpolated"]["alpha"].get<double>(), alpha, 1e-6);
      // Against the ground truth interpolated at that instant: the odometer's
      // own error at the two frames, carried linearly, leaves what the
      // timing adds (a wrong frame or fraction shows as metres per second
      // times its error).
      const Eigen::Vector3d error_a = pose_of(a["T"]).translation() - truth(k).translation();
      const Eigen::Vector3d error_b = pose_of(b["T"]).translation() - truth(k + 1).translation();
      const Pose truth_between = interpolate(truth(k), truth(k + 1), alpha);
      const Eigen::Vector3d error = pose_of(p["T"]).translation() - truth_between.translation();
      worst_mm = std::max(worst_mm, 1e3 * (error - ((1 - alpha) * error_a + alpha * error_b)).norm());
      // The rendered motion itself between the frames (a walk's sway at
      // 6.7 m/s here: 90 frames for 20 m), for the figures.
      path_mm = std::max(path_mm, 1e3 * (truth_between.translation() - truth(k + alpha).translation()).norm());
      // The same instant on the capture clocks gives the same pose.
      for (const char* clock : {"t_monotonic", "t_wall"}) {
        const double ta = a["interpolated"]["from"][clock].get<double>();
        const double tb = b["interpolated"]["from"][clock].get<double>();
        const json q = at(clock, ta + alpha * (tb - ta));
        ASSERT_TRUE(q["ok"].get<bool>()) << q.dump();
        EXPECT_EQ(q["interpolated"]["from"]["frame"], k) << clock;
        // Beyond what the clock's seconds as a double resolve over this
        // interval: t_wall's 0.24 us is 1/140 of a frame at 30 Hz, but a
        // replay catching up after a stall of the machine captures two
        // frames a few milliseconds apart.
        const double resolution = 2 * (std::nextafter(tb, 2 * tb) - tb);  // two ulps, of t and of the frame
        const double step_mm = 1e3 * (pose_of(b["T"]).translation() - pose_of(a["T"]).translation()).norm();
        const double resolved_mm = step_mm * resolution / (tb - ta);
        const double apart_mm = 1e3 * (pose_of(q["T"]).translation() - pose_of(p["T"]).translation()).norm();
        worst_clock_mm = std::max(worst_clock_mm, apart_mm - resolved_mm);
      }
      ++checked;
    }
  }
  // Every pose carries the covariance of the scanner pose; it grows with the walk.
  auto sigma_mm = [&](int frame) {
    const json p = at("t_source", frame / 30.0);
    EXPECT_TRUE(p.contains("covariance")) << p.dump();
    Matrix6 C = Matrix6::Zero();
    for (int r = 0; r < 6; ++r)
      for (int col = 0; col < 6; ++col) C(r, col) = p["covariance"][r][col].get<double>();
    EXPECT_LT((C - C.transpose()).cwiseAbs().maxCoeff(), 1e-12 * C.cwiseAbs().maxCoeff());
    EXPECT_GT(C.diagonal().minCoeff(), 0.0);
    return 1e3 * std::sqrt(C.topLeftCorner<3, 3>().trace());
  };
  EXPECT_LT(sigma_mm(5), sigma_mm(85));
  RecordProperty("interpolation_error_mm", std::to_string(worst_mm));
  std::printf("[ figures ] pose at a time, %d instants at 30 Hz: %.4f mm from the interpolated truth beyond the "
              "frames' own error; capture clocks agree to %.4f mm beyond their resolution; the rendered path strays %.2f mm from the chord\n",
              checked, worst_mm, worst_clock_mm, path_mm);
  // A wrong frame would be 6.7 m/s / 30 Hz = 0.22 m here, a fraction off by 0.01 2 mm.
  EXPECT_LT(worst_mm, 0.1);
  // Measured below zero: nothing beyond the clocks' resolution. A fraction
  // off by 0.0001 would be 0.02 mm here.
  EXPECT_LT(worst_clock_mm, 0.01);

  EXPECT_EQ(at("t_source", -1.0)["error"]["code"], "out_of_history");
  EXPECT_EQ(at("t_source", 100.0)["error"]["code"], "out_of_history");
  EXPECT_EQ(c.request(R"({"cmd":"pose","t_source":1,"t_wall":2})")["error"]["code"], "bad_argument");
  EXPECT_EQ(c.request(R"({"cmd":"pose","t_source":"soon"})")["error"]["code"], "bad_argument");
  EXPECT_EQ(daemon.stop(), 0);
}

TEST(Vodomd, PoseAtATimeInALostIntervalIsRefused) {
  test::TempDir dir;
  test::Daemon daemon((dir.path() / "state").string(),
                      {"--source", "synthetic:textureless", "--set", "synthetic_size=160x128"});
  ASSERT_TRUE(daemon.ready()) << daemon.log_text();
  test::LineClient c(daemon.unix_socket());
  c.read_json();
  const json lost = test::wait_for_pose(c, [](const json& p) { return p["state"] == "lost"; }, 60);
  ASSERT_EQ(lost["state"], "lost");
  const json reply = c.request(R"({"cmd":"pose","t_source":)" + std::to_string(lost["t_source"].get<double>()) + "}");
  ASSERT_FALSE(reply["ok"].get<bool>()) << reply.dump();
  EXPECT_EQ(reply["error"]["code"], "not_tracking") << reply.dump();
}

TEST(Vodomd, SnapshotWaitsForTheRigToStandStill) {
  test::TempDir dir;
  const std::string seq = (dir.path() / "stations").string();
  synth::SyntheticSource source(test::small_options("stations", 260));
  synth::write_sequence(source, seq);
  const Trajectory gt = *source.groundtruth();
  auto truth = [&](int frame) { return gt.front().T.inverse() * gt[static_cast<std::size_t>(frame)].T; };
  // Station k stands from unit 90k to 90k + 30 (of 390): frames 60 to 80 for the second.
  // Four seconds to settle, not two: under the sanitizers the replay falls
  // behind real time (decoding and tracking share the two cores), and the
  // station comes up to two seconds after the request (measured 1.97 s).
  test::Daemon daemon((dir.path() / "state").string(),
                      {"--source", seq, "--realtime", "--set", "snapshot_settle_s=4"});
  ASSERT_TRUE(daemon.ready()) << "see " << daemon.log_path();
  test::LineClient c(daemon.unix_socket());
  c.read_json();
  const json walking = test::wait_for_pose(c, [](const json& p) { return p["frame"].get<int>() >= 40; }, 30);
  ASSERT_EQ(walking["state"], "tracking") << walking.dump();
  const int asked_at = walking["frame"].get<int>();
  ASSERT_LT(asked_at, 55) << "the walk went on too far to test";
  const json snap = c.request(R"({"cmd":"snapshot","scan":"second station"})", 10);
  ASSERT_TRUE(snap["ok"].get<bool>()) << snap.dump();
  const int frame = snap["frame"].get<int>();
  EXPECT_GE(frame, 62) << "stored before the rig stopped";
  EXPECT_LE(frame, 80) << "stored after the rig left the station";
  EXPECT_GE(snap["still"]["frames"].get<int>(), 3);
  EXPECT_LE(snap["still"]["spread_mm"].get<double>(), 3.0);
  EXPECT_GT(snap["still"]["waited_s"].get<double>(), 0.5);  // about 20 frames at 20 Hz
  EXPECT_LT(snap["still"]["waited_s"].get<double>(), 4.0);
  const Pose station = truth(70);
  const double stored_mm = 1e3 * (pose_of(snap["T"]).translation() - station.translation()).norm();
  const double before_mm = 1e3 * (pose_of(walking["T"]).translation() - station.translation()).norm();
  std::printf("[ figures ] snapshot asked at frame %d while walking, stored at frame %d after %.2f s: %.1f mm from the "
              "station's truth (the last pose before it: %.1f mm)\n",
              asked_at, frame, snap["still"]["waited_s"].get<double>(), stored_mm, before_mm);
  EXPECT_LT(stored_mm, before_mm);
  EXPECT_LT(stored_mm, 20.0);  // measured 13.4 mm (the odometer's drift to the station), plus half
  // The stored record holds the same.
  const json list = c.request(R"({"cmd":"snapshots"})");
  ASSERT_EQ(list["snapshots"].size(), 1u);
  EXPECT_EQ(list["snapshots"][0]["still"]["frames"], snap["still"]["frames"]);
  EXPECT_EQ(daemon.stop(), 0);
}

TEST(Vodomd, SnapshotWhileTheRigNeverStopsIsRefusedAsMoving) {
  test::TempDir dir;
  test::Daemon daemon((dir.path() / "state").string(),
                      {"--source", "synthetic:line", "--realtime", "--set", "synthetic_size=160x128", "--set",
                       "snapshot_settle_s=0.5"});
  ASSERT_TRUE(daemon.ready()) << daemon.log_text();
  test::LineClient c(daemon.unix_socket());
  c.read_json();
  test::wait_for_pose(c, [](const json& p) { return p["state"] == "tracking" && p["frame"].get<int>() > 10; }, 30);
  const json refused = c.request("snapshot walking");
  ASSERT_FALSE(refused["ok"].get<bool>()) << refused.dump();
  EXPECT_EQ(refused["error"]["code"], "moving");
  EXPECT_GE(refused["error"]["waited_s"].get<double>(), 0.5);
  EXPECT_GT(refused["error"]["spread_mm"].get<double>(), 10.0);  // 1 m/s over 0.3 s
  EXPECT_TRUE(c.request(R"({"cmd":"snapshots"})")["snapshots"].empty());
  // Today's behaviour on request.
  EXPECT_TRUE(c.request(R"({"cmd":"snapshot","wait":false})")["ok"].get<bool>());
}

TEST(Vodomd, SiteOriginSurvivesSigkillAndARestartAndResetClearsIt) {
  test::TempDir dir;
  const std::string state = (dir.path() / "state").string();
  const Pose site_pose = test::make_pose({0.02, 1.2, -0.01}, {2500.5, 1200.25, 101.5});
  Pose T_site_origin, held;
  std::int64_t epoch = 0;
  {
    test::Daemon daemon(state, {"--source", "synthetic:line", "--set", "synthetic_size=160x128"});
    ASSERT_TRUE(daemon.ready()) << daemon.log_text();
    test::LineClient c(daemon.unix_socket());
    c.read_json();
    test::wait_for_pose(c, [](const json& p) { return p["state"] == "tracking" && p["frame"].get<int>() > 20; }, 30);
    EXPECT_EQ(c.request(R"({"cmd":"set_origin","T_site_scanner":[[1,0,0,0],[0,1,0,0],[0,0,2,0],[0,0,0,1]]})")
                  ["error"]["code"],
              "bad_argument");
    EXPECT_EQ(c.request("set_origin")["error"]["code"], "bad_argument");
    const json set = c.request(R"({"cmd":"set_origin","T_site_scanner":)" + matrix_text(site_pose) + "}");
    ASSERT_TRUE(set["ok"].get<bool>()) << set.dump();
    T_site_origin = pose_of(set["T_site_origin"]);
    epoch = set["epoch"].get<std::int64_t>();
    // The frame it was set at is that site pose.
    const Pose at_set = T_site_origin * pose_of(c.request(R"({"cmd":"pose","t_source":)" +
                                                          std::to_string(set["frame"].get<int>() / 20.0) + "}")["T_scanner"]);
    EXPECT_LT((at_set.matrix() - site_pose.matrix()).cwiseAbs().maxCoeff(), 1e-6);
    // Every later pose has its site pose.
    const json pose = test::wait_for_pose(c, [&](const json& p) { return p["frame"] > set["frame"]; }, 10);
    ASSERT_TRUE(pose.contains("T_site")) << pose.dump();
    EXPECT_LT((pose_of(pose["T_site"]).matrix() - (T_site_origin * pose_of(pose["T_scanner"])).matrix()).cwiseAbs().maxCoeff(),
              1e-9);
    const json snap = c.request(R"({"cmd":"snapshot","wait":false})");
    ASSERT_TRUE(snap.contains("T_site")) << snap.dump();
    // The held pose is saved each second: once the replay has ended and its
    // last frame is on disk, kill.
    const json last = test::wait_for_pose(c, [](const json& p) { return p["frame"] == 399; }, 30);
    json held_json;
    ASSERT_TRUE(test::wait_until(
        [&] {
          std::ifstream in(fs::path(state) / "held_pose.json");
          held_json = json::parse(in, nullptr, false);
          return !held_json.is_discarded() && held_json.value("frame", -1) == 399;
        },
        5))
        << "the held pose was not saved";
    daemon.kill_hard();
    held = pose_of(held_json["T"]);
    EXPECT_LT((held.matrix() - pose_of(last["T"]).matrix()).cwiseAbs().maxCoeff(), 1e-12);
    EXPECT_EQ(held_json["epoch"], epoch);
  }
  {
    // The rig stands still where it was (a static view): the pose stays the held one.
    test::Daemon daemon(state, {"--source", "synthetic:static", "--set", "synthetic_size=160x128"});
    ASSERT_TRUE(daemon.ready()) << daemon.log_text();
    test::LineClient c(daemon.unix_socket());
    c.read_json();
    const json pose = test::wait_for_pose(c, [](const json& p) { return p["state"] == "tracking"; }, 30);
    EXPECT_EQ(pose["epoch"], epoch) << daemon.log_text();
    EXPECT_LT((pose_of(pose["T"]).translation() - held.translation()).norm(), 0.005) << pose.dump();
    ASSERT_TRUE(pose.contains("T_site")) << pose.dump();
    EXPECT_LT((pose_of(pose["T_site"]).matrix() - (T_site_origin * pose_of(pose["T_scanner"])).matrix()).cwiseAbs().maxCoeff(),
              1e-9);
    const json health = c.request("health");
    EXPECT_LT((pose_of(health["site_origin"]["T_site_origin"]).matrix() - T_site_origin.matrix()).cwiseAbs().maxCoeff(), 1e-12);
    EXPECT_TRUE(health["clock"].contains("synchronised")) << health["clock"].dump();
    EXPECT_NE(daemon.log_text().find("resuming epoch"), std::string::npos);

    const json reset = c.request("reset");
    ASSERT_TRUE(reset["ok"].get<bool>()) << reset.dump();
    EXPECT_FALSE(c.request("pose").contains("T_site"));
    EXPECT_TRUE(c.request("health")["site_origin"].is_null());
    EXPECT_FALSE(fs::exists(fs::path(state) / "site_origin.json"));
    EXPECT_EQ(daemon.stop(), 0);
  }
  {
    // Restarted after the reset: the new epoch, no site origin.
    test::Daemon daemon(state, {"--source", "synthetic:static", "--set", "synthetic_size=160x128"});
    ASSERT_TRUE(daemon.ready()) << daemon.log_text();
    test::LineClient c(daemon.unix_socket());
    c.read_json();
    const json pose = test::wait_for_pose(c, [](const json& p) { return p["state"] == "tracking"; }, 30);
    EXPECT_EQ(pose["epoch"], epoch + 1);
    EXPECT_FALSE(pose.contains("T_site"));
  }
}

// The slow loop's way back (docs/api.md, `correct`): a registration says
// where a snapshot really was; the pose goes on from there, later snapshots
// agree with it, watchers hear of it, and the journal keeps it across a
// restart.
TEST(Vodomd, ACorrectionMovesThePoseOnAndStaysInTheJournal) {
  test::TempDir dir;
  const std::string state = (dir.path() / "state").string();
  const std::vector<std::string> args = {"--source", "synthetic:static", "--set", "synthetic_size=160x128",
                                         "--set", "loop=true"};
  Pose corrected;
  {
    test::Daemon daemon(state, args);
    ASSERT_TRUE(daemon.ready()) << daemon.log_text();
    test::LineClient c(daemon.unix_socket()), watcher(daemon.unix_socket());
    c.read_json();
    watcher.read_json();
    test::wait_for_pose(c, [](const json& p) { return p["state"] == "tracking" && p["frame"].get<int>() > 10; }, 30);
    const json snap = c.request(R"({"cmd":"snapshot","wait":false})");
    ASSERT_TRUE(snap["ok"].get<bool>()) << snap.dump();
    const Pose stored = pose_of(snap["T_scanner"]);
    ASSERT_TRUE(watcher.request(R"({"cmd":"watch","enable":true,"rate":5})")["ok"].get<bool>());

    // Refused: no such snapshot, not a rigid pose, fields missing.
    const std::string seq = std::to_string(snap["seq"].get<int>());
    EXPECT_EQ(c.request(R"({"cmd":"correct","seq":99,"T_scanner":)" + matrix_text(stored) + "}")["error"]["code"],
              "unknown_snapshot");
    EXPECT_EQ(c.request(R"({"cmd":"correct","seq":)" + seq + R"(,"T_scanner":[[1,0,0,0],[0,1,0,0],[0,0,2,0],[0,0,0,1]]})")
                  ["error"]["code"],
              "bad_argument");
    EXPECT_EQ(c.request(R"({"cmd":"correct","seq":)" + seq + "}")["error"]["code"], "bad_argument");
    EXPECT_EQ(c.request("correct")["error"]["code"], "bad_argument");

    // Really it was 10 cm and 1.1 degrees away.
    corrected = stored * test::make_pose({0.0, 0.02, 0.0}, {0.1, 0.0, 0.05});
    const int before = c.request("pose")["frame"].get<int>();
    const json fixed = c.request(R"({"cmd":"correct","seq":)" + seq + R"(,"T_scanner":)" + matrix_text(corrected) + "}");
    ASSERT_TRUE(fixed["ok"].get<bool>()) << fixed.dump();
    EXPECT_TRUE(fixed["applied"].get<bool>()) << fixed.dump();
    EXPECT_NEAR(fixed["correction_mm"].get<double>(), 1e3 * std::hypot(0.1, 0.05), 1.0);
    // The rig stands still: the pose now is the corrected one (the
    // odometer's own jitter at rest is well below a millimetre).
    // The first pose right after it, and one of a frame computed afterwards.
    EXPECT_LT(1e3 * (pose_of(c.request("pose")["T_scanner"]).translation() - corrected.translation()).norm(), 2.0);
    const json now = test::wait_for_pose(c, [&](const json& p) { return p["frame"].get<int>() > before + 2; }, 5);
    const Pose T_now = pose_of(now["T_scanner"]);
    EXPECT_LT(1e3 * (T_now.translation() - corrected.translation()).norm(), 2.0) << now.dump();
    EXPECT_LT(rotation_angle_deg(T_now.linear().transpose() * corrected.linear()), 0.05);
    // The watcher hears of it.
    bool heard = false;
    for (int i = 0; i < 20 && !heard; ++i) {
      const json line = watcher.read_json(2);
      heard = line.value("class", "") == "event" && line.value("event", "") == "corrected" && line["seq"] == snap["seq"];
    }
    EXPECT_TRUE(heard);
    // A later snapshot agrees with the correction and says it was taken under it.
    const json later = c.request(R"({"cmd":"snapshot","wait":false})");
    ASSERT_TRUE(later["ok"].get<bool>()) << later.dump();
    EXPECT_LT(1e3 * (pose_of(later["T_scanner"]).translation() - corrected.translation()).norm(), 2.0);
    EXPECT_TRUE(later.contains("T_correction")) << later.dump();
    const json list = c.request(R"({"cmd":"snapshots"})");
    ASSERT_EQ(list["snapshots"].size(), 2u);
    EXPECT_LT((pose_of(list["snapshots"][0]["corrected"]["T_scanner"]).matrix() - corrected.matrix()).cwiseAbs().maxCoeff(),
              1e-12);
    EXPECT_LT((pose_of(list["snapshots"][0]["T_scanner"]).matrix() - stored.matrix()).cwiseAbs().maxCoeff(), 1e-12);
    EXPECT_EQ(daemon.stop(), 0);
  }
  {
    // After a restart the journal still knows; a correction of a snapshot
    // from before the start is stored but moves nothing.
    test::Daemon daemon(state, args);
    ASSERT_TRUE(daemon.ready()) << daemon.log_text();
    test::LineClient c(daemon.unix_socket());
    c.read_json();
    const json list = c.request(R"({"cmd":"snapshots"})");
    ASSERT_EQ(list["snapshots"].size(), 2u) << list.dump();
    EXPECT_LT((pose_of(list["snapshots"][0]["corrected"]["T_scanner"]).matrix() - corrected.matrix()).cwiseAbs().maxCoeff(),
              1e-12);
    test::wait_for_pose(c, [](const json& p) { return p["state"] == "tracking"; }, 30);
    const json again = c.request(R"({"cmd":"correct","seq":1,"T_scanner":)" + matrix_text(corrected) + "}");
    ASSERT_TRUE(again["ok"].get<bool>()) << again.dump();
    EXPECT_FALSE(again["applied"].get<bool>());
    EXPECT_NE(again["note"].get<std::string>().find("before vodomd last started"), std::string::npos) << again.dump();
  }
}

TEST(Vodomd, ARestartLongAfterTheLastPoseStartsANewOrigin) {
  test::TempDir dir;
  const std::string state = (dir.path() / "state").string();
  std::int64_t epoch = 0;
  {
    test::Daemon daemon(state, {"--source", "synthetic:line", "--set", "synthetic_size=160x128"});
    ASSERT_TRUE(daemon.ready()) << daemon.log_text();
    test::LineClient c(daemon.unix_socket());
    c.read_json();
    epoch = test::wait_for_pose(c, [](const json& p) { return p["frame"].get<int>() > 20; }, 30)["epoch"].get<std::int64_t>();
    EXPECT_EQ(daemon.stop(), 0);
  }
  test::Daemon daemon(state, {"--source", "synthetic:static", "--set", "synthetic_size=160x128", "--set",
                              "resume_within_s=0"});
  ASSERT_TRUE(daemon.ready()) << daemon.log_text();
  test::LineClient c(daemon.unix_socket());
  c.read_json();
  const json pose = test::wait_for_pose(c, [](const json& p) { return p["state"] == "tracking"; }, 30);
  EXPECT_EQ(pose["epoch"], epoch + 1);
  EXPECT_LT(pose_of(pose["T"]).translation().norm(), 0.01);
}

}  // namespace
}  // namespace vodom
