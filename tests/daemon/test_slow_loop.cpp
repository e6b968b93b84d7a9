// The slow loop (docs/product.md, "Scans and the slow loop"): vodomd replays
// a walk past five scan stations with an odometer that drifts (the seed
// profile); at each station a snapshot is taken, the scans so far are
// registered from the snapshots' poses with `vodom register`, and the result
// is fed back (`--feedback`). Each snapshot stores the correction it was
// taken under, so the same run also gives what the odometer alone would
// have said: the table of the two.
#include <gtest/gtest.h>

#include <cstdio>
#include <filesystem>

#include "core/metrics.h"
#include "daemon/journal.h"
#include "drivers/synthetic.h"
#include "tests/daemon/daemon_harness.h"
#include "tests/support/test_support.h"

namespace vodom {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

struct Off {
  double mm = 0, deg = 0;
};

Off off(const Pose& a, const Pose& b) {
  return {1e3 * (a.translation() - b.translation()).norm(), rotation_angle_deg(a.linear().transpose() * b.linear())};
}

TEST(SlowLoop, FeedingTheRegistrationBackHoldsEveryStationToOneStationsDrift) {
  test::TempDir dir;
  const fs::path seq = dir.path() / "stations";
  // The stations walk in four times its time (780 frames at 10 Hz: 6 s at
  // each station, 12 s between them), so that a registration fits between
  // two stations even on a machine busy with other tests.
  synth::SynthOptions o = test::small_options("stations", 780);
  o.fps = 10;
  synth::SyntheticSource source(o);
  synth::write_sequence(source, seq.string());
  const std::vector<int> stations = source.station_frames();
  ASSERT_EQ(stations.size(), 5u);
  synth::ScanOptions scan;
  scan.step_deg = 0.6;
  synth::write_scans(source, seq.string(), stations, scan);

  test::Daemon daemon((dir.path() / "state").string(),
                      {"--source", seq.string(), "--set", "profile=seed", "--set", "realtime=true", "--set",
                       "alignment=" + (seq / "stereoAlign.yml").string()});
  ASSERT_TRUE(daemon.ready()) << daemon.log_text();
  test::LineClient c(daemon.port());
  c.read_json();
  std::vector<std::string> scans;
  for (std::size_t k = 0; k < stations.size(); ++k) {
    // Into the station's still stretch, then the snapshot.
    const int from = stations[k] - 20, to = stations[k] + 20;  // the rig stands 30 frames either side
    const json at = test::wait_for_pose(c, [&](const json& p) { return p["frame"].get<int>() >= from; }, 60);
    ASSERT_LE(at["frame"].get<int>(), to) << "station " << k + 1 << " passed while the last registration ran";
    const json snap = c.request(R"({"cmd":"snapshot","wait":false,"scan":")" + std::to_string(k + 1) + "\"}");
    ASSERT_TRUE(snap["ok"].get<bool>()) << snap.dump();
    ASSERT_EQ(snap["seq"].get<int>(), static_cast<int>(k + 1));
    char name[32];
    std::snprintf(name, sizeof name, "%03d.ply", static_cast<int>(k + 1));
    scans.push_back((seq / "scans" / name).string());
    if (k == 0) continue;
    // Register the scans so far from the snapshots' poses (asked of vodomd
    // itself) and feed it back. The seed profile drifts 12 to 14 % here
    // (0.6 m and up to 5 degrees a move, more when the machine is busy and
    // frames are dropped): the first correspondences reach 2 m.
    const std::string address = "127.0.0.1:" + std::to_string(daemon.port());
    std::string command =
        test::binary("vodom").string() + " register --reach 2.0 --host " + address + " --feedback " + address;
    for (const std::string& s : scans) command += " " + s;
    std::string log;
    ASSERT_EQ(test::run_command(command + " 2>&1", &log), 0) << log;
    EXPECT_NE(log.find("snapshot " + std::to_string(k + 1) + ": corrected by"), std::string::npos) << log;
    EXPECT_NE(log.find("the pose follows"), std::string::npos) << log;
  }

  // Each snapshot as taken (with the corrections then in force), and as the
  // odometer alone had it, against the truth relative to the first station.
  const json list = c.request(R"({"cmd":"snapshots"})");
  ASSERT_EQ(list["snapshots"].size(), stations.size());
  const Pose first = source.T_world_rect(stations[0]) * synth::scanner_mount();
  Off worst_with, worst_without, worst_step;
  Pose previous_alone = Pose::Identity(), previous_truth = Pose::Identity();
  std::printf("[ figures  ] slow loop, seed profile, stations 320x256, scans at %.1f deg:\n", scan.step_deg);
  for (std::size_t k = 0; k < stations.size(); ++k) {
    const json& s = list["snapshots"][k];
    const Pose taken = test::pose_of(s["T_scanner"]);
    const Pose alone =
        (s.contains("T_correction") ? test::pose_of(s["T_correction"]) : Pose::Identity()).inverse(Eigen::Isometry) * taken;
    const Pose truth = first.inverse(Eigen::Isometry) * source.T_world_rect(stations[k]) * synth::scanner_mount();
    const Off with = off(taken, truth), without = off(alone, truth);
    // The drift of the one move that led here: the odometer's step against the true one.
    const Off step = k == 0 ? Off{} : off(previous_alone.inverse(Eigen::Isometry) * alone, previous_truth.inverse(Eigen::Isometry) * truth);
    std::printf("[ figures  ]   station %zu: with feedback %6.1f mm %5.2f deg; odometer alone %6.1f mm %5.2f deg; "
                "this move's own drift %6.1f mm %5.2f deg\n",
                k + 1, with.mm, with.deg, without.mm, without.deg, step.mm, step.deg);
    // Fed back, a station is off by about the drift of the move that led to
    // it (measured: at most 40 mm, 7.6 %, and 0.65 deg more, with the
    // machine busy; margin: a tenth and 25 mm, 1 deg).
    if (k > 0) {
      EXPECT_LT(with.mm, 1.1 * step.mm + 25.0) << "station " << k + 1;
      EXPECT_LT(with.deg, 1.1 * step.deg + 1.0) << "station " << k + 1;
    }
    worst_with.mm = std::max(worst_with.mm, with.mm);
    worst_with.deg = std::max(worst_with.deg, with.deg);
    worst_without.mm = std::max(worst_without.mm, without.mm);
    worst_without.deg = std::max(worst_without.deg, without.deg);
    worst_step.mm = std::max(worst_step.mm, step.mm);
    worst_step.deg = std::max(worst_step.deg, step.deg);
    previous_alone = alone;
    previous_truth = truth;
  }
  // Alone, the odometer's error grows from station to station (measured:
  // to 1.93 m, three times the largest move's drift).
  EXPECT_GT(worst_without.mm, 2.0 * worst_step.mm);
  EXPECT_GT(worst_without.mm, worst_with.mm + 500.0);
}

}  // namespace
}  // namespace vodom
