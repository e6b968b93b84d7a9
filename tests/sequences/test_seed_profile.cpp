// The seed profile (the thesis' method) end to end on every rendered
// scenario at reduced size, and on the shared recordings where present.
//
// The bounds are loose on purpose: they catch a broken pipeline, not measure
// the method (that is what `vodom run` / `vodom eval` report). The seed is not
// tuned to pass tighter ones.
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

struct RunResult {
  std::vector<Pose> estimate, groundtruth;
  int frames = 0, lost = 0;
  bool all_finite = true;
  Evaluation evaluation;
};

RunResult run_seed(FrameSource& source) {
  RunResult r;
  Odometer odometer(source.calibration(), Params::seed());
  Trajectory trajectory;
  while (auto frame = source.next()) {
    const OdometryResult result = odometer.process(*frame);
    ++r.frames;
    r.lost += result.state == TrackingState::lost;
    r.all_finite &= result.T_origin_cam.matrix().allFinite();
    trajectory.push_back({result.t_ns, result.T_origin_cam});
  }
  const Association a = associate_by_time(*source.groundtruth(), trajectory, 60'000'000);
  r.estimate = a.estimate;
  r.groundtruth = a.groundtruth;
  r.evaluation = evaluate(a.groundtruth, a.estimate);
  return r;
}

void record(const std::string& name, const RunResult& r) {
  const Evaluation& e = r.evaluation;
  std::printf("[ figures  ] %-12s frames %4d lost %3d  path %6.2f m  end %.3f m (%.2f %%)  rot %.2f deg  "
              "ATE %.3f m  t_err %.2f %%\n",
              name.c_str(), r.frames, r.lost, e.path_length_m, e.end_error_m, e.end_error_pct, e.end_rotation_deg,
              e.ate_rmse_m, e.translation_error_pct);
  ::testing::Test::RecordProperty("end_error_pct", std::to_string(e.end_error_pct));
  ::testing::Test::RecordProperty("end_rotation_deg", std::to_string(e.end_rotation_deg));
  ::testing::Test::RecordProperty("lost_frames", r.lost);
}

struct Case {
  const char* scenario;
  int frames;
};

void PrintTo(const Case& c, std::ostream* os) { *os << c.scenario << " x" << c.frames; }

class SeedScenario : public ::testing::TestWithParam<Case> {};

TEST_P(SeedScenario, RunsEndToEndWithAPoseEveryFrame) {
  const Case c = GetParam();
  synth::SyntheticSource source(test::small_options(c.scenario, c.frames));
  const RunResult r = run_seed(source);
  record(c.scenario, r);
  EXPECT_EQ(r.frames, c.frames);
  EXPECT_EQ(static_cast<int>(r.estimate.size()), c.frames);
  EXPECT_TRUE(r.all_finite);
  if (std::string(c.scenario) == "textureless") {
    EXPECT_GT(r.lost, 0) << "a bare wall filling the view must lose track";
  } else {
    EXPECT_EQ(r.lost, 0) << "track lost on a textured scene";
  }
  if (std::string(c.scenario) == "line") {
    EXPECT_LT(r.evaluation.end_error_pct, 20.0);
    EXPECT_GT(r.evaluation.path_length_m, 19.0);
  }
  if (std::string(c.scenario) == "static") {
    // Standing still, the thesis' frame-to-frame integration drifts slowly; a
    // broken pipeline wanders off by metres.
    EXPECT_LT(r.evaluation.end_error_m, 0.1);
  }
  if (std::string(c.scenario) == "turntable") {
    EXPECT_LT(r.evaluation.end_rotation_deg, 20.0);
  }
}

INSTANTIATE_TEST_SUITE_P(Rendered, SeedScenario,
                         ::testing::Values(Case{"line", 120}, Case{"turntable", 120}, Case{"promenade", 160},
                                           Case{"static", 60}, Case{"stations", 130}, Case{"textureless", 100}),
                         [](const auto& info) { return std::string(info.param.scenario); });

TEST(SeedRecorded, KittiTurn) {
  const auto dir = test::shared_data("kitti-turn");
  if (!dir) GTEST_SKIP() << "../shared/data/kitti-turn is absent";
  auto seq = open_sequence(dir->string());
  const RunResult r = run_seed(*seq);
  record("kitti-turn", r);
  EXPECT_TRUE(r.all_finite);
  EXPECT_EQ(r.lost, 0);
  // The car turns about 25 deg; the seed gets roughly half of that wrong
  // (large image motion, far points, no robust estimation), a turn the wrong
  // way or a transposed rotation would be off by about 50.
  EXPECT_LT(r.evaluation.end_rotation_deg, 20.0);
}

TEST(SeedRecorded, EurocStatic) {
  const auto dir = test::shared_data("euroc-static");
  if (!dir) GTEST_SKIP() << "../shared/data/euroc-static is absent";
  auto seq = open_sequence(dir->string());
  const RunResult r = run_seed(*seq);
  record("euroc-static", r);
  EXPECT_TRUE(r.all_finite);
  EXPECT_EQ(r.frames, 95);
  EXPECT_LT(r.evaluation.end_error_m, 0.5);
}

}  // namespace
}  // namespace vodom
