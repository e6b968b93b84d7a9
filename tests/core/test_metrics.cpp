// Evaluation metrics against values computed independently here.
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <cmath>

#include "core/metrics.h"
#include "tests/support/test_support.h"

namespace vodom {
namespace {

// 101 poses along z, 0.1 m apart: a 10 m straight line.
std::vector<Pose> straight_line() {
  std::vector<Pose> poses;
  for (int i = 0; i <= 100; ++i) poses.push_back(test::make_pose({0, 0, 0}, {0, 0, 0.1 * i}));
  return poses;
}

TEST(Evaluate, ScaledLineGivesItsScaleErrorEverywhere) {
  const std::vector<Pose> gt = straight_line();
  std::vector<Pose> est;
  for (const Pose& p : gt) est.push_back(test::make_pose({0, 0, 0}, 1.02 * p.translation()));
  const Evaluation ev = evaluate(gt, est);
  EXPECT_NEAR(ev.path_length_m, 10.0, 1e-9);
  EXPECT_NEAR(ev.end_error_m, 0.2, 1e-9);
  EXPECT_NEAR(ev.end_error_pct, 2.0, 1e-9);
  EXPECT_NEAR(ev.end_rotation_deg, 0.0, 1e-9);
  ASSERT_FALSE(ev.segments.empty());
  for (const SegmentError& s : ev.segments) EXPECT_NEAR(s.translation_pct, 2.0, 1e-6) << s.length_m;
  EXPECT_NEAR(ev.translation_error_pct, 2.0, 1e-6);
  EXPECT_NEAR(ev.rotation_error_deg_per_m, 0.0, 1e-9);
  // Best rigid fit of z' = 1.02 z to z is a shift; the rest is 0.02 (z - mean z).
  double mean = 0, var = 0;
  for (const Pose& p : gt) mean += p.translation().z() / gt.size();
  for (const Pose& p : gt) var += std::pow(p.translation().z() - mean, 2) / gt.size();
  EXPECT_NEAR(ev.ate_rmse_m, 0.02 * std::sqrt(var), 1e-9);
  EXPECT_NEAR(ev.rpe_translation_rmse_m, 0.002, 1e-9);
}

TEST(Evaluate, YawDriftGivesItsRotationError) {
  // The estimate turns 0.1 deg per frame about y while the truth goes straight.
  const std::vector<Pose> gt = straight_line();
  std::vector<Pose> est = {Pose::Identity()};
  const Pose step_truth = test::make_pose({0, 0, 0}, {0, 0, 0.1});
  const Pose turn = test::make_pose({0, 0.1 * M_PI / 180, 0}, {0, 0, 0});
  for (int i = 1; i <= 100; ++i) est.push_back(est.back() * step_truth * turn);
  const Evaluation ev = evaluate(gt, est, {5.0});
  EXPECT_NEAR(ev.end_rotation_deg, 10.0, 1e-9);
  EXPECT_NEAR(ev.rpe_rotation_rmse_deg, 0.1, 1e-9);
  ASSERT_EQ(ev.segments.size(), 1u);
  // Every 5 m segment spans 50 frames: 5 deg over 5 m.
  EXPECT_NEAR(ev.segments[0].rotation_deg_per_m, 1.0, 1e-9);
  // The end point of an arc: independent closed form of the composed steps.
  Eigen::Vector3d p = Eigen::Vector3d::Zero();
  double yaw = 0;
  for (int i = 0; i < 100; ++i) {
    p += Eigen::Vector3d(std::sin(yaw), 0, std::cos(yaw)) * 0.1;
    yaw += 0.1 * M_PI / 180;
  }
  EXPECT_NEAR(ev.end_error_m, (p - Eigen::Vector3d(0, 0, 10)).norm(), 1e-9);
}

TEST(Evaluate, IsRelativeToTheFirstPoseOfEach) {
  // The same motion seen from another world frame is no error at all.
  const std::vector<Pose> gt = straight_line();
  const Pose offset = test::make_pose({0.3, 1.0, -0.2}, {5, -2, 7});
  std::vector<Pose> est;
  for (const Pose& p : gt) est.push_back(offset * p);
  const Evaluation ev = evaluate(gt, est);
  EXPECT_LT(ev.end_error_m, 1e-9);
  EXPECT_LT(ev.ate_rmse_m, 1e-9);
  EXPECT_LT(ev.translation_error_pct, 1e-7);
}

// Stands (10 poses), walks 2 m along z, stands (10), walks 3 m, stands (10).
std::vector<Pose> stations_walk() {
  std::vector<double> z(10, 0.0);
  for (int i = 1; i <= 20; ++i) z.push_back(0.1 * i);
  for (int i = 0; i < 9; ++i) z.push_back(2.0);
  for (int i = 1; i <= 30; ++i) z.push_back(2.0 + 0.1 * i);
  for (int i = 0; i < 9; ++i) z.push_back(5.0);
  std::vector<Pose> poses;
  for (double v : z) poses.push_back(test::make_pose({0, 0, 0}, {0, 0, v}));
  return poses;
}

TEST(Evaluate, StationsGiveTheirErrorAndTheWalkFromTheOneBefore) {
  const std::vector<Pose> gt = stations_walk();
  // The first walk 1 % long, the second 2 % short; the last station turned by 0.5 deg.
  std::vector<Pose> est;
  for (std::size_t i = 0; i < gt.size(); ++i) {
    const double z = gt[i].translation().z();
    const double v = z <= 2.0 ? 1.01 * z : 2.02 + 0.98 * (z - 2.0);
    est.push_back(test::make_pose({0, i >= 68 ? 0.5 * M_PI / 180 : 0.0, 0}, {0, 0, v}));
  }
  const Evaluation ev = evaluate(gt, est);
  ASSERT_EQ(ev.stations.size(), 3u);
  const std::size_t spans[3][2] = {{0, 9}, {29, 38}, {68, 77}};
  for (int k = 0; k < 3; ++k) {
    EXPECT_EQ(ev.stations[k].first, spans[k][0]) << k;
    EXPECT_EQ(ev.stations[k].last, spans[k][1]) << k;
  }
  EXPECT_NEAR(ev.stations[0].position_m, 0.0, 1e-12);
  EXPECT_NEAR(ev.stations[0].walk_m, 0.0, 1e-12);
  EXPECT_NEAR(ev.stations[0].walk_error_pct, 0.0, 1e-12);
  EXPECT_NEAR(ev.stations[1].position_m, 0.02, 1e-9);
  EXPECT_NEAR(ev.stations[1].rotation_deg, 0.0, 1e-9);
  EXPECT_NEAR(ev.stations[1].walk_m, 2.0, 1e-9);
  EXPECT_NEAR(ev.stations[1].walk_error_pct, 1.0, 1e-7);
  EXPECT_NEAR(ev.stations[2].position_m, 0.04, 1e-9);
  EXPECT_NEAR(ev.stations[2].rotation_deg, 0.5, 1e-9);
  EXPECT_NEAR(ev.stations[2].walk_m, 3.0, 1e-9);
  EXPECT_NEAR(ev.stations[2].walk_error_pct, -2.0, 1e-7);

  // A frozen estimate: each station as far off as the truth has walked, no walk at all.
  const Evaluation frozen = evaluate(gt, std::vector<Pose>(gt.size(), Pose::Identity()));
  ASSERT_EQ(frozen.stations.size(), 3u);
  EXPECT_NEAR(frozen.stations[2].position_m, 5.0, 1e-9);
  EXPECT_NEAR(frozen.stations[1].walk_error_pct, -100.0, 1e-9);
  EXPECT_NEAR(frozen.stations[2].walk_error_pct, -100.0, 1e-9);
}

TEST(FindStations, APauseShorterThanTheLeastIsNone) {
  // Four poses in one place are a pause, five a station; turning on the spot is moving.
  std::vector<Pose> poses;
  for (int i = 0; i < 4; ++i) poses.push_back(test::make_pose({0, 0, 0}, {0, 0, 0}));
  for (int i = 1; i <= 5; ++i) poses.push_back(test::make_pose({0, 0, 0}, {0, 0, 0.1 * i}));
  for (int i = 0; i < 3; ++i) poses.push_back(test::make_pose({0, 0, 0}, {0, 0, 0.5}));
  for (int i = 1; i <= 5; ++i) poses.push_back(test::make_pose({0, 0.01 * i, 0}, {0, 0, 0.5}));
  const std::vector<StationSpan> none = find_stations(poses);
  EXPECT_TRUE(none.empty()) << none.size() << " found, the first at " << (none.empty() ? 0 : none[0].first);
  Stillness four;
  four.min_frames = 4;
  const std::vector<StationSpan> short_ones = find_stations(poses, four);
  ASSERT_EQ(short_ones.size(), 2u);
  EXPECT_EQ(short_ones[0].first, 0u);
  EXPECT_EQ(short_ones[0].last, 3u);
  // The walk's last pose is the pause's first.
  EXPECT_EQ(short_ones[1].first, 8u);
  EXPECT_EQ(short_ones[1].last, 11u);
  // A recorded truth at 4 frames a second: steps of 0.4 mm are still, and a
  // second is four steps, five poses; both runs of six poses are stations.
  std::vector<Pose> noisy;
  for (int i = 0; i < 12; ++i) noisy.push_back(test::make_pose({0, 0, 0}, {0.0004 * (i % 2), 0, i < 6 ? 0.0 : 1.0}));
  const std::vector<StationSpan> recorded = find_stations(noisy, stillness_at(4.0));
  ASSERT_EQ(recorded.size(), 2u);
  EXPECT_EQ(recorded[0].first, 0u);
  EXPECT_EQ(recorded[0].last, 5u);
  EXPECT_EQ(recorded[1].first, 6u);
  EXPECT_EQ(recorded[1].last, 11u);
  EXPECT_TRUE(find_stations(noisy).empty()) << "a rendered truth's stillness is exact";
}

TEST(SegmentLengths, FollowKittiOrAShorterLadder) {
  EXPECT_EQ(default_segment_lengths(1000).front(), 100);
  EXPECT_EQ(default_segment_lengths(1000).back(), 800);
  const auto room = default_segment_lengths(20.0);
  ASSERT_EQ(room.size(), 8u);
  EXPECT_DOUBLE_EQ(room.front(), 2.0);
  EXPECT_LE(room.back(), 0.8 * 20.0);
  EXPECT_DOUBLE_EQ(default_segment_lengths(14.0).front(), 1.0);
  EXPECT_DOUBLE_EQ(default_segment_lengths(60.0).front(), 5.0);
  EXPECT_TRUE(default_segment_lengths(0.02).empty());
}

TEST(Associate, InterpolatesGroundTruthBetweenStamps) {
  Trajectory gt = {{0, test::make_pose({0, 0, 0}, {0, 0, 0})},
                   {100, test::make_pose({0, 0.2, 0}, {1, 0, 0})},
                   {1000, test::make_pose({0, 0, 0}, {2, 0, 0})}};
  Trajectory est = {
      {25, Pose::Identity()}, {100, Pose::Identity()}, {600, Pose::Identity()}, {2000, Pose::Identity()}};
  const Association a = associate_by_time(gt, est, 200);
  ASSERT_EQ(a.groundtruth.size(), 2u);  // 600 lies 500 from its neighbours; 2000 beyond the end
  EXPECT_EQ(a.dropped, 2);
  EXPECT_NEAR(a.groundtruth[0].translation().x(), 0.25, 1e-12);
  EXPECT_NEAR(rotation_angle_deg(a.groundtruth[0].linear()), 0.05 * 180 / M_PI, 1e-9);
  EXPECT_NEAR(a.groundtruth[1].translation().x(), 1.0, 1e-12);
}

}  // namespace
}  // namespace vodom

namespace vodom {
namespace {

TEST(Percentile, NearestRank) {
  std::vector<double> v;
  for (int i = 100; i >= 1; --i) v.push_back(i);  // 1..100, reversed
  EXPECT_EQ(percentile(v, 0.5), 50.0);
  EXPECT_EQ(percentile(v, 0.99), 99.0);
  EXPECT_EQ(percentile(v, 1.0), 100.0);
  EXPECT_EQ(percentile(v, 0.0), 1.0);
  EXPECT_EQ(percentile({7.0}, 0.99), 7.0);
  EXPECT_EQ(percentile({}, 0.5), 0.0);
}

}  // namespace
}  // namespace vodom
