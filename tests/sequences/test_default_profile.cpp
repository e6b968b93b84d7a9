// The default profile end to end, side by side with the seed on the same
// frames: every rendered scenario at reduced size and the shared recordings
// where present. The bounds are the product's figures (measured at full size
// with `vodom bench` / `vodom eval`) with margins for the smaller images.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>

#include "core/metrics.h"
#include "core/odometer.h"
#include "drivers/recorded.h"
#include "drivers/synthetic.h"
#include "tests/support/test_support.h"

namespace vodom {
namespace {

struct ProfileRun {
  std::vector<Pose> estimate, groundtruth;
  std::vector<TrackingState> states;
  std::vector<double> quality;
  int lost = 0;
  bool all_finite = true;
  Evaluation evaluation;
};

ProfileRun run_profile(const std::vector<StereoFrame>& frames, const StereoCalibration& calibration,
                       const Trajectory& groundtruth, const std::string& profile) {
  ProfileRun r;
  Odometer odometer(calibration, Params::from_profile(profile));
  Trajectory trajectory;
  for (const StereoFrame& frame : frames) {
    const OdometryResult result = odometer.process(frame);
    r.lost += result.state == TrackingState::lost;
    r.states.push_back(result.state);
    r.quality.push_back(result.quality);
    r.all_finite &= result.T_origin_cam.matrix().allFinite();
    trajectory.push_back({result.t_ns, result.T_origin_cam});
  }
  const Association a = associate_by_time(groundtruth, trajectory, 30'000'000);
  r.estimate = a.estimate;
  r.groundtruth = a.groundtruth;
  r.evaluation = evaluate(a.groundtruth, a.estimate);
  return r;
}

void print(const std::string& name, const std::string& profile, const ProfileRun& r) {
  const Evaluation& e = r.evaluation;
  std::printf(
      "[ figures  ] %-12s %-7s lost %3d  path %6.2f m  end %.4f m (%.3f %%)  rot %.3f deg  ATE %.4f m  "
      "t_err %.3f %%\n",
      name.c_str(), profile.c_str(), r.lost, e.path_length_m, e.end_error_m, e.end_error_pct,
      e.end_rotation_deg, e.ate_rmse_m, e.translation_error_pct);
}

struct Both {
  ProfileRun seed, standard;
};

Both run_both(FrameSource& source, const std::string& name) {
  std::vector<StereoFrame> frames;
  while (auto f = source.next()) frames.push_back(std::move(*f));
  const Trajectory gt = *source.groundtruth();
  Both b{run_profile(frames, source.calibration(), gt, "seed"),
         run_profile(frames, source.calibration(), gt, "default")};
  print(name, "seed", b.seed);
  print(name, "default", b.standard);
  ::testing::Test::RecordProperty("default_end_error_pct",
                                  std::to_string(b.standard.evaluation.end_error_pct));
  ::testing::Test::RecordProperty("seed_end_error_pct", std::to_string(b.seed.evaluation.end_error_pct));
  return b;
}

// Pose of frame i relative to the first, estimate against truth.
Pose relative(const std::vector<Pose>& poses, std::size_t i) { return poses.front().inverse() * poses[i]; }

double position_error_m(const ProfileRun& r, std::size_t i) {
  return (relative(r.estimate, i).translation() - relative(r.groundtruth, i).translation()).norm();
}

double rotation_error_deg(const ProfileRun& r, std::size_t i) {
  return rotation_angle_deg((relative(r.groundtruth, i).inverse() * relative(r.estimate, i)).rotation());
}

// The rendered scenarios at half size (640x512) and at the scenario's own
// frame rate: the motion per frame is the product's, the images have half
// its resolution.
synth::SyntheticSource scenario(const std::string& name, int frames = 0) {
  return synth::SyntheticSource(test::small_options(name, frames, {640, 512}));
}

TEST(DefaultProfile, StandingStillDoesNotDrift) {
  auto source = scenario("static", 300);
  const Both b = run_both(source, "static");
  const ProfileRun& r = b.standard;
  EXPECT_EQ(r.lost, 0);
  double worst_m = 0, worst_deg = 0;
  for (std::size_t i = 0; i < r.estimate.size(); ++i) {
    worst_m = std::max(worst_m, position_error_m(r, i));
    worst_deg = std::max(worst_deg, rotation_error_deg(r, i));
  }
  std::printf("[ figures  ] static default: largest deviation %.3f mm, %.4f deg\n", 1e3 * worst_m, worst_deg);
  // Full size: under 0.5 mm and 0.01 deg. A frame-to-frame integrator (the
  // seed) random-walks; the keyframe reference does not.
  EXPECT_LT(worst_m, 0.0005);
  EXPECT_LT(worst_deg, 0.01);
  EXPECT_LT(b.standard.evaluation.end_error_m, b.seed.evaluation.end_error_m);
}

TEST(DefaultProfile, Line) {
  auto source = scenario("line");
  const Both b = run_both(source, "line");
  EXPECT_EQ(b.standard.lost, 0);
  EXPECT_GT(b.standard.evaluation.path_length_m, 19.0);
  EXPECT_LT(b.standard.evaluation.end_error_pct, 0.5);
  EXPECT_LT(b.standard.evaluation.end_error_pct, 0.5 * b.seed.evaluation.end_error_pct);
}

TEST(DefaultProfile, Turntable) {
  auto source = scenario("turntable");
  const Both b = run_both(source, "turntable");
  EXPECT_EQ(b.standard.lost, 0);
  EXPECT_LT(b.standard.evaluation.end_rotation_deg, 0.3);
  EXPECT_LT(b.standard.evaluation.end_rotation_deg, 0.5 * b.seed.evaluation.end_rotation_deg);
}

TEST(DefaultProfile, Promenade) {
  auto source = scenario("promenade");
  const Both b = run_both(source, "promenade");
  EXPECT_EQ(b.standard.lost, 0);
  EXPECT_LT(b.standard.evaluation.end_error_pct, 0.5);
  EXPECT_LT(b.standard.evaluation.end_error_pct, 0.5 * b.seed.evaluation.end_error_pct);
}

TEST(DefaultProfile, EveryStationWhereItIs) {
  auto source = scenario("stations");
  const Both b = run_both(source, "stations");
  const ProfileRun& r = b.standard;
  EXPECT_EQ(r.lost, 0);
  // Stations: runs of frames where the truth does not move.
  std::vector<std::pair<std::size_t, std::size_t>> stations;
  for (std::size_t i = 1; i < r.groundtruth.size(); ++i) {
    const bool still = (r.groundtruth[i].translation() - r.groundtruth[i - 1].translation()).norm() < 1e-9;
    if (!still) continue;
    if (!stations.empty() && stations.back().second == i - 1) {
      stations.back().second = i;
    } else {
      stations.emplace_back(i - 1, i);
    }
  }
  ASSERT_EQ(stations.size(), 5u);
  // While standing, the pose holds; from one station to the next (the
  // pre-alignment of consecutive scans), it is right to millimetres.
  double worst_hold_m = 0, worst_m = 0, worst_deg = 0;
  for (std::size_t k = 0; k < stations.size(); ++k) {
    // From the third frame on: the scenario's walk ends with a small jump into
    // the station pose, which the first frames still see.
    const auto [arrival, last] = stations[k];
    const std::size_t first = arrival + 2;
    for (std::size_t i = first; i <= last; ++i) {
      worst_hold_m =
          std::max(worst_hold_m, (r.estimate[i].translation() - r.estimate[first].translation()).norm());
    }
    if (k == 0) continue;
    const std::size_t a = stations[k - 1].second, c = stations[k].second;
    const Pose est = r.estimate[a].inverse() * r.estimate[c];
    const Pose gt = r.groundtruth[a].inverse() * r.groundtruth[c];
    const double e_m = (est.translation() - gt.translation()).norm();
    const double e_deg = rotation_angle_deg((gt.inverse() * est).rotation());
    std::printf("[ figures  ] stations default: station %zu from %zu: %.2f mm, %.4f deg over %.2f m\n", k,
                k - 1, 1e3 * e_m, e_deg, gt.translation().norm());
    worst_m = std::max(worst_m, e_m);
    worst_deg = std::max(worst_deg, e_deg);
  }
  std::printf(
      "[ figures  ] stations default: worst %.2f mm, %.4f deg; largest drift while standing %.3f mm\n",
      1e3 * worst_m, worst_deg, 1e3 * worst_hold_m);
  EXPECT_LT(worst_hold_m, 0.0005);
  // Full size: within 5 mm and 0.1 deg. These images have half its
  // resolution, so twice the pixel noise: twice those, and some margin.
  EXPECT_LT(worst_m, 0.016);
  EXPECT_LT(worst_deg, 0.2);
}

TEST(DefaultProfile, BareWallIsLostWithoutPhantomMotion) {
  auto source = scenario("textureless");
  const Both b = run_both(source, "textureless");
  const ProfileRun& r = b.standard;
  EXPECT_GT(r.lost, 0) << "a bare wall filling the view must be reported";
  // No reported step is more than 1 cm off the true step: while lost the pose
  // is held (that is not motion reported), and the recovery continues from it.
  double worst = 0;
  for (std::size_t i = 1; i < r.estimate.size(); ++i) {
    if (r.states[i] != TrackingState::tracking) continue;
    const Eigen::Vector3d est = (r.estimate[i - 1].inverse() * r.estimate[i]).translation();
    const Eigen::Vector3d gt = (r.groundtruth[i - 1].inverse() * r.groundtruth[i]).translation();
    worst = std::max(worst, (est - gt).norm());
  }
  std::printf("[ figures  ] textureless default: %d lost, largest step error %.2f mm\n", r.lost, 1e3 * worst);
  EXPECT_LT(worst, 0.01);
  // Tracking quality falls while the wall fills the view.
  double lost_quality = 0, tracking_quality = 0;
  int lost_n = 0, tracking_n = 0;
  for (std::size_t i = 0; i < r.states.size(); ++i) {
    if (r.states[i] == TrackingState::lost) lost_quality += r.quality[i], ++lost_n;
    if (r.states[i] == TrackingState::tracking) tracking_quality += r.quality[i], ++tracking_n;
  }
  ASSERT_GT(tracking_n, 0);
  EXPECT_EQ(lost_quality, 0.0);
  EXPECT_GT(tracking_quality / tracking_n, 0.3);
}

Both run_recorded(const std::string& name) {
  auto seq = open_sequence(test::shared_data(name)->string());
  return run_both(*seq, name);
}

TEST(DefaultRecorded, KittiTurnBetterThanSeed) {
  if (!test::shared_data("kitti-turn")) GTEST_SKIP() << "../shared/data/kitti-turn is absent";
  const Both b = run_recorded("kitti-turn");
  EXPECT_EQ(b.standard.lost, 0);
  EXPECT_LT(b.standard.evaluation.translation_error_pct, b.seed.evaluation.translation_error_pct);
  EXPECT_LT(b.standard.evaluation.ate_rmse_m, b.seed.evaluation.ate_rmse_m);
}

TEST(DefaultRecorded, EurocStaticAtRest) {
  if (!test::shared_data("euroc-static")) GTEST_SKIP() << "../shared/data/euroc-static is absent";
  const Both b = run_recorded("euroc-static");
  EXPECT_EQ(b.standard.lost, 0);
  EXPECT_LT(b.standard.evaluation.end_error_m, 0.005);
  EXPECT_LT(b.standard.evaluation.ate_rmse_m, b.seed.evaluation.ate_rmse_m);
}

}  // namespace
}  // namespace vodom
