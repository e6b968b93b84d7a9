// Horn's method, the depth-weighted translation, the outlier rejection and
// pose accumulation, on exact constructed data.
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <random>

#include "core/metrics.h"
#include "core/motion.h"
#include "tests/support/test_support.h"

namespace vodom {
namespace {

std::vector<Eigen::Vector3d> random_cloud(std::mt19937& rng, int n, double z_min = 1.0) {
  std::uniform_real_distribution<double> xy(-3, 3), z(z_min, 9);
  std::vector<Eigen::Vector3d> points;
  for (int i = 0; i < n; ++i) points.emplace_back(xy(rng), xy(rng), z(rng));
  return points;
}

Pose random_motion(std::mt19937& rng, double max_angle, double max_translation) {
  std::normal_distribution<double> g(0, 1);
  std::uniform_real_distribution<double> u(0, 1);
  Eigen::Vector3d axis(g(rng), g(rng), g(rng));
  axis.normalize();
  Eigen::Vector3d t(g(rng), g(rng), g(rng));
  return test::make_pose(axis * max_angle * u(rng), t.normalized() * max_translation * u(rng));
}

std::vector<Eigen::Vector3d> transformed(const Pose& T, const std::vector<Eigen::Vector3d>& points) {
  std::vector<Eigen::Vector3d> out;
  for (const auto& p : points) out.push_back(T * p);
  return out;
}

double pose_difference(const Pose& a, const Pose& b) {
  return (a.matrix() - b.matrix()).cwiseAbs().maxCoeff();
}

TEST(Horn, RecoversRandomRigidMotionsExactly) {
  std::mt19937 rng(42);
  for (int trial = 0; trial < 200; ++trial) {
    const auto from = random_cloud(rng, 3 + trial % 50);
    const Pose truth = random_motion(rng, M_PI, 5.0);
    const auto T = horn(from, transformed(truth, from));
    ASSERT_TRUE(T.has_value());
    EXPECT_LT(pose_difference(*T, truth), 1e-9) << "trial " << trial;
  }
}

TEST(Horn, RotationIsNotTransposed) {
  // An asymmetric rotation: R and R^T differ by far more than the tolerance.
  std::mt19937 rng(1);
  const auto from = random_cloud(rng, 20);
  const Pose truth = test::make_pose({0.1, 0.3, -0.2}, {0.5, -0.2, 1.0});
  const auto T = horn(from, transformed(truth, from));
  ASSERT_TRUE(T.has_value());
  EXPECT_LT((T->linear() - truth.linear()).norm(), 1e-9);
  EXPECT_GT((T->linear().transpose() - truth.linear()).norm(), 0.1);
}

TEST(Horn, RefusesDegenerateInput) {
  EXPECT_FALSE(horn({}, {}).has_value());
  const std::vector<Eigen::Vector3d> two = {{0, 0, 1}, {1, 0, 1}};
  EXPECT_FALSE(horn(two, two).has_value());
  const std::vector<Eigen::Vector3d> line = {{0, 0, 1}, {1, 1, 2}, {2, 2, 3}, {3, 3, 4}};
  EXPECT_FALSE(horn(line, line).has_value());
  const std::vector<Eigen::Vector3d> same = {{1, 1, 1}, {1, 1, 1}, {1, 1, 1}};
  EXPECT_FALSE(horn(same, same).has_value());
  const std::vector<Eigen::Vector3d> nan = {{NAN, 0, 1}, {1, 0, 1}, {0, 1, 1}};
  EXPECT_FALSE(horn(nan, nan).has_value());
}

TEST(WeightedTranslation, IsTheWeightedMeanOfPerPointTranslations) {
  const Eigen::Matrix3d R = Eigen::AngleAxisd(0.2, Eigen::Vector3d::UnitY()).toRotationMatrix();
  const std::vector<Eigen::Vector3d> from = {{0, 0, 1}, {1, 0, 2}, {0, 1, 4}};
  // Per-point translations t_i = to_i - R from_i: (1,0,0), (0,2,0), (0,0,4).
  const std::vector<Eigen::Vector3d> t = {{1, 0, 0}, {0, 2, 0}, {0, 0, 4}};
  std::vector<Eigen::Vector3d> to;
  for (int i = 0; i < 3; ++i) to.push_back(R * from[i] + t[i]);
  const std::vector<double> w = {1.0, 2.0, 5.0};
  const Eigen::Vector3d expected = (1.0 * t[0] + 2.0 * t[1] + 5.0 * t[2]) / 8.0;
  EXPECT_LT((weighted_translation(R, from, to, w) - expected).norm(), 1e-12);
  EXPECT_LT((weighted_translation(R, from, to, {}) - (t[0] + t[1] + t[2]) / 3.0).norm(), 1e-12);
}

TEST(EstimateMotion, UsesDepthWeightsOneOverZPrevTimesZCur) {
  // Exact data: the translation is the 1/(z_prev z_cur)-weighted formula and the truth.
  std::mt19937 rng(3);
  const auto cur = random_cloud(rng, 4);
  const Pose truth = test::make_pose({0, 0, 0}, {0.1, 0, 0.2});
  auto prev = transformed(truth, cur);
  MotionParams params;
  params.outlier_factor = 1e9;  // no rejection here
  const MotionEstimate e = estimate_motion(prev, cur, params);
  ASSERT_EQ(e.status, MotionStatus::ok);
  std::vector<double> w;
  for (std::size_t i = 0; i < cur.size(); ++i) w.push_back(1.0 / (prev[i].z() * cur[i].z()));
  const Eigen::Vector3d expected = weighted_translation(e.T_prev_cur.linear(), cur, prev, w);
  EXPECT_LT((e.T_prev_cur.translation() - expected).norm(), 1e-12);
  EXPECT_LT(pose_difference(e.T_prev_cur, truth), 1e-9);

  // With noisy far points, the weighted estimate is closer than the plain mean.
  std::vector<Eigen::Vector3d> cur2 = {{0, 0, 1}, {1, 0, 1.2}, {0, 1, 1.1}, {-1, 0, 8}, {0, -1, 9}};
  std::vector<Eigen::Vector3d> prev2 = transformed(truth, cur2);
  prev2[3] += Eigen::Vector3d(0, 0, 0.3);  // far points: large depth error
  prev2[4] += Eigen::Vector3d(0, 0, 0.3);
  MotionParams plain = params;
  plain.depth_weighted_translation = false;
  const double err_weighted =
      (estimate_motion(prev2, cur2, params).T_prev_cur.translation() - truth.translation()).norm();
  const double err_plain =
      (estimate_motion(prev2, cur2, plain).T_prev_cur.translation() - truth.translation()).norm();
  EXPECT_LT(err_weighted, 0.5 * err_plain);
}

TEST(EstimateMotion, RemovesTwentyPercentGrossOutliersAndIsExactAgain) {
  std::mt19937 rng(9);
  std::uniform_real_distribution<double> u(-1, 1);
  for (int trial = 0; trial < 50; ++trial) {
    // Points from 3 m on, so that no gross error puts a point near the camera,
    // where stereo would never triangulate it.
    const auto cur = random_cloud(rng, 200, 3.0);
    const Pose truth = random_motion(rng, 0.2, 0.3);
    auto prev = transformed(truth, cur);
    std::vector<bool> outlier(cur.size(), false);
    for (std::size_t i = 0; i < cur.size(); i += 5) {  // 20 %
      // Gross errors of similar size (1.0 .. 1.2 m): the one-pass 3x-mean rule
      // is meant for these, not for a spread of error sizes.
      prev[i] += Eigen::Vector3d(u(rng), u(rng), u(rng)).normalized() * (1.1 + 0.1 * u(rng));
      outlier[i] = true;
    }
    const MotionEstimate e = estimate_motion(prev, cur, MotionParams{});
    ASSERT_EQ(e.status, MotionStatus::ok);
    for (std::size_t i = 0; i < cur.size(); ++i) {
      EXPECT_EQ(e.inlier[i] != 0, !outlier[i]) << "trial " << trial << " point " << i;
    }
    EXPECT_EQ(e.inliers, 160);
    EXPECT_LT(pose_difference(e.T_prev_cur, truth), 1e-9) << "trial " << trial;
    EXPECT_LT(e.residual_rms_m, 1e-9);
  }
}

TEST(EstimateMotion, ReportsTooFewAndDegeneratePoints) {
  EXPECT_EQ(estimate_motion({}, {}, MotionParams{}).status, MotionStatus::too_few_points);
  const std::vector<Eigen::Vector3d> two = {{0, 0, 1}, {1, 0, 1}};
  EXPECT_EQ(estimate_motion(two, two, MotionParams{}).status, MotionStatus::too_few_points);
  const std::vector<Eigen::Vector3d> line = {{0, 0, 1}, {1, 0, 1}, {2, 0, 1}, {3, 0, 1}};
  const MotionEstimate e = estimate_motion(line, line, MotionParams{});
  EXPECT_EQ(e.status, MotionStatus::degenerate);
  EXPECT_TRUE(e.T_prev_cur.matrix().allFinite());
}

TEST(Accumulate, ChainOfEstimatesReproducesTheTrajectory) {
  // Cameras along a known path see the same landmarks; each frame-to-frame
  // estimate is accumulated and must equal T_cam0_camk exactly.
  std::mt19937 rng(5);
  std::vector<Eigen::Vector3d> world = random_cloud(rng, 100);
  std::vector<Pose> T_world_cam = {Pose::Identity()};
  for (int k = 1; k < 30; ++k) T_world_cam.push_back(T_world_cam.back() * random_motion(rng, 0.05, 0.1));
  Pose T = Pose::Identity(), T_wrong = Pose::Identity();
  for (std::size_t k = 1; k < T_world_cam.size(); ++k) {
    const auto prev = transformed(T_world_cam[k - 1].inverse(), world);
    const auto cur = transformed(T_world_cam[k].inverse(), world);
    const MotionEstimate e = estimate_motion(prev, cur, MotionParams{});
    ASSERT_EQ(e.status, MotionStatus::ok);
    T = accumulate(T, e.T_prev_cur);
    T_wrong = e.T_prev_cur * T_wrong;  // the wrong order
  }
  const Pose truth = T_world_cam.front().inverse() * T_world_cam.back();
  EXPECT_LT(pose_difference(T, truth), 1e-8);
  EXPECT_GT(pose_difference(T_wrong, truth), 1e-3);
}

}  // namespace
}  // namespace vodom
