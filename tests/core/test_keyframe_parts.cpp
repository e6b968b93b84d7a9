// The keyframe method's parts on synthetic problems with known answers: the
// projection and pose Jacobians against numeric derivatives, the windowed
// bundle adjustment (exact without noise, its covariance honest with it, the
// gauge held), the robust motion with half the correspondences wrong, and
// grid detection, rectified stereo matching and checked tracking on
// rendered images with the renderer's true depth.
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <cstring>
#include <random>
#include <opencv2/imgproc.hpp>
#include <set>

#include "core/bundle_adjustment.h"
#include "core/features.h"
#include "core/image.h"
#include "core/keyframe_odometer.h"
#include "core/metrics.h"
#include "core/stereo_motion.h"
#include "drivers/synthetic.h"
#include "tests/support/test_support.h"

namespace vodom {
namespace {

using Vector6 = Eigen::Matrix<double, 6, 1>;

RectifiedRig test_rig() {
  RectifiedRig rig;
  rig.fx = 520;
  rig.fy = 518;
  rig.cx = 322;
  rig.cy = 247;
  rig.cx_right = 318;
  rig.baseline_m = 0.12;
  return rig;
}

// The increment delta with T_a = se3_step(delta) * T_b, to first order.
Vector6 increment(const Pose& T_a, const Pose& T_b) {
  const Pose D = T_a * T_b.inverse(Eigen::Isometry);
  const Eigen::AngleAxisd aa(D.rotation());
  Vector6 d;
  d << D.translation(), aa.angle() * aa.axis();
  return d;
}

double median(std::vector<double> v) {
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(v.size() / 2), v.end());
  return v[v.size() / 2];
}

double quantile(std::vector<double> v, double q) {
  std::sort(v.begin(), v.end());
  return v[static_cast<std::size_t>(q * static_cast<double>(v.size() - 1))];
}

// --- Jacobians ---

TEST(Jacobians, ProjectionAndPoseJacobiansMatchTheirNumericDerivatives) {
  const RectifiedRig rig = test_rig();
  std::mt19937 rng(4);
  std::uniform_real_distribution<double> u(-1, 1);
  constexpr double h = 1e-6;
  for (int trial = 0; trial < 50; ++trial) {
    const Eigen::Vector3d p(1.5 * u(rng), 1.0 * u(rng), 3.0 + 2.0 * u(rng));
    // project
    const Eigen::Matrix3d J = rig.project_jacobian(p);
    for (int k = 0; k < 3; ++k) {
      Eigen::Vector3d e = Eigen::Vector3d::Zero();
      e[k] = h;
      const Eigen::Vector3d numeric = (rig.project(p + e) - rig.project(p - e)) / (2 * h);
      EXPECT_LT((J.col(k) - numeric).norm(), 1e-5 * std::max(1.0, numeric.norm())) << "column " << k;
    }
    // a pose mapping a point into the camera, and its inverse
    const Pose T = test::make_pose(0.3 * Eigen::Vector3d(u(rng), u(rng), u(rng)),
                                   0.2 * Eigen::Vector3d(u(rng), u(rng), u(rng)));
    const Eigen::Vector3d x = T.inverse() * p;  // so that T * x = p is in front
    const Matrix36 Jq = pose_jacobian(rig, T * x);
    const Eigen::Vector3d p_cur = p + Eigen::Vector3d(0.05, -0.02, 0.1);
    const Matrix36 Js = inverse_pose_jacobian(rig, T.rotation(), p_cur, T.inverse() * p_cur);
    for (int k = 0; k < 6; ++k) {
      Vector6 d = Vector6::Zero();
      d[k] = h;
      const Eigen::Vector3d nq =
          (rig.project(se3_step(d) * T * x) - rig.project(se3_step(-d) * T * x)) / (2 * h);
      const Eigen::Vector3d ns = (rig.project((se3_step(d) * T).inverse() * p_cur) -
                                  rig.project((se3_step(-d) * T).inverse() * p_cur)) /
                                 (2 * h);
      EXPECT_LT((Jq.col(k) - nq).norm(), 1e-4 * std::max(1.0, nq.norm())) << "pose column " << k;
      EXPECT_LT((Js.col(k) - ns).norm(), 1e-4 * std::max(1.0, ns.norm())) << "inverse pose column " << k;
    }
  }
  // The check can fail: a rotation part of the wrong sign is caught.
  const Eigen::Vector3d q(0.4, -0.3, 2.5);
  Matrix36 wrong = pose_jacobian(rig, q);
  wrong.rightCols<3>() = -wrong.rightCols<3>();
  Vector6 d = Vector6::Zero();
  d[4] = h;
  const Eigen::Vector3d numeric = (rig.project(se3_step(d) * q) - rig.project(se3_step(-d) * q)) / (2 * h);
  EXPECT_GT((wrong.col(4) - numeric).norm(), 1.0);
}

// --- Windowed bundle adjustment ---

struct SyntheticWindow {
  std::vector<Pose> T_origin_kf;         // the truth
  std::vector<Eigen::Vector3d> points;   // the truth, origin frame
  BundleProblem problem;                 // with exact observations
};

// Five keyframes walking 0.3 m apart past a wall of points 2-6 m away; each
// point is observed by every keyframe that sees it in front of it.
SyntheticWindow synthetic_window(const RectifiedRig& rig, std::uint32_t seed) {
  SyntheticWindow w;
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(-1, 1);
  for (int k = 0; k < 5; ++k) {
    w.T_origin_kf.push_back(test::make_pose({0.01 * k, 0.04 * k, 0.003 * k}, {0.3 * k, 0.02 * k, 0.1 * k}));
  }
  for (int j = 0; j < 300; ++j) w.points.emplace_back(0.6 + 2.5 * u(rng), 1.2 * u(rng), 4.0 + 2.0 * u(rng));
  w.problem.T_origin_kf = w.T_origin_kf;
  w.problem.points = w.points;
  w.problem.fixed = 1;
  for (int k = 0; k < 5; ++k) {
    const Pose T_kf_origin = w.T_origin_kf[static_cast<std::size_t>(k)].inverse();
    for (int j = 0; j < 300; ++j) {
      const Eigen::Vector3d q = T_kf_origin * w.points[static_cast<std::size_t>(j)];
      const StereoObservation o = rig.project(q);
      if (q.z() < 0.5 || o.x() < 0 || o.x() > 640 || o.y() < 0 || o.y() > 480 || o.z() < 0) continue;
      w.problem.observations.push_back({k, j, o});
    }
  }
  return w;
}

TEST(BundleAdjustment, RecoversPosesAndPointsExactlyWithoutNoiseAndHoldsTheGauge) {
  const RectifiedRig rig = test_rig();
  SyntheticWindow w = synthetic_window(rig, 3);
  BundleProblem& p = w.problem;
  std::mt19937 rng(9);
  std::normal_distribution<double> g(0, 1);
  for (std::size_t k = 1; k < p.T_origin_kf.size(); ++k) {
    p.T_origin_kf[k] = p.T_origin_kf[k] * test::make_pose({0.005 * g(rng), 0.005 * g(rng), 0.005 * g(rng)},
                                                          {0.02 * g(rng), 0.02 * g(rng), 0.02 * g(rng)});
  }
  for (Eigen::Vector3d& x : p.points) x += 0.02 * Eigen::Vector3d(g(rng), g(rng), g(rng));
  const Pose fixed_before = p.T_origin_kf[0];
  const BundleReport report = bundle_adjust(rig, p, 50, 1.0);
  EXPECT_TRUE(report.improved);
  EXPECT_GT(report.initial_rms_px, 1.0);
  EXPECT_LT(report.final_rms_px, 1e-8);
  EXPECT_TRUE(p.T_origin_kf[0].matrix() == fixed_before.matrix()) << "the fixed keyframe moved";
  for (std::size_t k = 1; k < p.T_origin_kf.size(); ++k) {
    const Vector6 d = increment(p.T_origin_kf[k], w.T_origin_kf[k]);
    EXPECT_LT(d.head<3>().norm(), 1e-9) << "keyframe " << k;
    EXPECT_LT(d.tail<3>().norm(), 1e-9) << "keyframe " << k;
  }
  // Points seen by two keyframes or more are refined; the others couple no
  // poses and are left as they were.
  std::vector<int> sightings(p.points.size(), 0);
  for (const BundleObservation& o : p.observations) ++sightings[static_cast<std::size_t>(o.point)];
  double worst_point = 0;
  int refined = 0;
  for (std::size_t j = 0; j < p.points.size(); ++j) {
    if (sightings[j] < 2) continue;
    ++refined;
    worst_point = std::max(worst_point, (p.points[j] - w.points[j]).norm());
  }
  EXPECT_GT(refined, 200);
  EXPECT_LT(worst_point, 1e-8);
}

TEST(BundleAdjustment, ErrorsUnderNoiseAgreeWithItsCovariance) {
  // Over many noisy trials, the normalised estimation error squared of the
  // free poses averages their dimension when the covariance is honest.
  const RectifiedRig rig = test_rig();
  constexpr double sigma_px = 0.3;
  std::mt19937 rng(21);
  std::normal_distribution<double> g(0, 1);
  const int trials = 60;
  double nees_sum = 0;
  int dimension = 0;
  for (int t = 0; t < trials; ++t) {
    SyntheticWindow w = synthetic_window(rig, static_cast<std::uint32_t>(100 + t));
    BundleProblem& p = w.problem;
    for (BundleObservation& o : p.observations) {
      o.observation += sigma_px * Eigen::Vector3d(g(rng), g(rng), g(rng));
    }
    // Huber far above the noise: the least-squares problem the covariance describes.
    bundle_adjust(rig, p, 30, 100.0);
    const Eigen::MatrixXd information = bundle_information(rig, p, 100.0);
    ASSERT_EQ(information.rows(), 24);
    dimension = static_cast<int>(information.rows());
    Eigen::VectorXd error(information.rows());
    for (std::size_t k = 1; k < p.T_origin_kf.size(); ++k) {
      // Increments of T_kf_origin, the adjustment's own state.
      error.segment<6>(static_cast<Eigen::Index>(6 * (k - 1))) =
          increment(w.T_origin_kf[k].inverse(), p.T_origin_kf[k].inverse());
    }
    nees_sum += error.dot(information * error) / (sigma_px * sigma_px);
  }
  const double mean_nees = nees_sum / trials;
  std::printf("[ figures  ] bundle adjustment: mean NEES %.2f for %d dimensions over %d trials\n", mean_nees,
              dimension, trials);
  EXPECT_GT(mean_nees, 0.75 * dimension);
  EXPECT_LT(mean_nees, 1.3 * dimension);
}

TEST(BundleAdjustment, NothingToAdjustIsReportedNotGuessed) {
  const RectifiedRig rig = test_rig();
  SyntheticWindow w = synthetic_window(rig, 5);
  BundleProblem all_fixed = w.problem;
  all_fixed.fixed = static_cast<int>(all_fixed.T_origin_kf.size());
  EXPECT_FALSE(bundle_adjust(rig, all_fixed, 10, 1.0).improved);
  BundleProblem single = w.problem;
  // Each point seen once: nothing couples the poses.
  std::set<int> seen;
  std::erase_if(single.observations, [&](const BundleObservation& o) { return !seen.insert(o.point).second; });
  const BundleReport r = bundle_adjust(rig, single, 10, 1.0);
  EXPECT_FALSE(r.improved);
  for (std::size_t k = 0; k < single.T_origin_kf.size(); ++k) {
    EXPECT_TRUE(single.T_origin_kf[k].isApprox(w.T_origin_kf[k]));
  }
}

// --- Robust motion ---

struct MotionProblem {
  Pose T_ref_cur;
  std::vector<StereoCorrespondence> correspondences;
  std::vector<bool> outlier;
};

MotionProblem motion_problem(const RectifiedRig& rig, double noise_px, double outlier_share, std::uint32_t seed) {
  MotionProblem m;
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(-1, 1), unit(0, 1);
  std::normal_distribution<double> g(0, 1);
  m.T_ref_cur = test::make_pose({0.01, -0.03, 0.005}, {0.08, -0.01, 0.15});
  const Pose T_cur_ref = m.T_ref_cur.inverse();
  while (m.correspondences.size() < 300) {
    // A room: 1.5 to 4.5 m deep.
    const Eigen::Vector3d x(2.0 * u(rng), 1.5 * u(rng), 3.0 + 1.5 * u(rng));  // reference frame
    StereoCorrespondence c;
    c.ref = rig.project(x) + noise_px * Eigen::Vector3d(g(rng), g(rng), g(rng));
    const bool wrong = unit(rng) < outlier_share;
    const Eigen::Vector3d x_cur =
        wrong ? Eigen::Vector3d(2.0 * u(rng), 1.5 * u(rng), 3.0 + 1.5 * u(rng)) : Eigen::Vector3d(T_cur_ref * x);
    c.cur = rig.project(x_cur) + noise_px * Eigen::Vector3d(g(rng), g(rng), g(rng));
    if (!rig.triangulate(c.ref, c.point_ref) || !rig.triangulate(c.cur, c.point_cur)) continue;
    m.correspondences.push_back(c);
    m.outlier.push_back(wrong);
  }
  return m;
}

TEST(RobustMotion, HalfTheCorrespondencesWrongNoiseFree) {
  const RectifiedRig rig = test_rig();
  const MotionProblem m = motion_problem(rig, 0.0, 0.5, 1);
  const RobustMotionEstimate e = estimate_motion_robust(rig, m.correspondences, {Pose::Identity()}, RobustParams{}, 7);
  ASSERT_EQ(e.status, MotionStatus::ok);
  const Vector6 d = increment(e.T_ref_cur, m.T_ref_cur);
  EXPECT_LT(d.head<3>().norm(), 1e-7);
  EXPECT_LT(d.tail<3>().norm(), 1e-8);
  int true_inliers = 0, wrong_accepted = 0, right_rejected = 0;
  for (std::size_t i = 0; i < m.outlier.size(); ++i) {
    true_inliers += !m.outlier[i];
    wrong_accepted += m.outlier[i] && e.inlier[i];
    right_rejected += !m.outlier[i] && !e.inlier[i];
  }
  EXPECT_EQ(wrong_accepted, 0);
  EXPECT_EQ(right_rejected, 0);
  EXPECT_EQ(e.inliers, true_inliers);
  EXPECT_LT(e.rms_px, 1e-6);
}

TEST(RobustMotion, HalfTheCorrespondencesWrongWithNoise) {
  const RectifiedRig rig = test_rig();
  constexpr double noise = 0.25;  // RobustParams::pixel_sigma
  double sum_t2 = 0, sum_r2 = 0, nees_t = 0;
  const int trials = 40;
  for (int t = 0; t < trials; ++t) {
    const MotionProblem m = motion_problem(rig, noise, 0.5, static_cast<std::uint32_t>(50 + t));
    const RobustMotionEstimate e = estimate_motion_robust(rig, m.correspondences, {Pose::Identity()},
                                                          RobustParams{}, static_cast<std::uint64_t>(t));
    ASSERT_EQ(e.status, MotionStatus::ok) << "trial " << t << ": " << e.inliers << " inliers";
    const Vector6 d = increment(e.T_ref_cur, m.T_ref_cur);
    sum_t2 += d.head<3>().squaredNorm();
    sum_r2 += d.tail<3>().squaredNorm();
    nees_t += d.head<3>().squaredNorm() / std::pow(e.translation_sigma_m, 2);
    int wrong_accepted = 0, right = 0;
    for (std::size_t i = 0; i < m.outlier.size(); ++i) {
      wrong_accepted += m.outlier[i] && e.inlier[i];
      right += !m.outlier[i];
    }
    EXPECT_LE(wrong_accepted, 2) << "trial " << t;
    EXPECT_GT(e.inliers, right * 9 / 10) << "trial " << t;
  }
  const double rms_t = std::sqrt(sum_t2 / trials), rms_r_deg = std::sqrt(sum_r2 / trials) * 180.0 / M_PI;
  // The reported 1-sigma is not yet calibrated (|error|^2 / sigma^2 should
  // average 1): printed here, for the work on honest uncertainty.
  std::printf("[ figures  ] robust motion, 50 %% wrong, 0.25 px noise: RMS error %.2f mm, %.4f deg; "
              "mean |dt|^2/sigma_t^2 %.2f\n",
              1e3 * rms_t, rms_r_deg, nees_t / trials);
  // Measured 0.79 mm and 0.016 deg (a room 1.5-4.5 m deep, 0.12 m baseline), plus half.
  EXPECT_LT(rms_t, 0.0012);
  EXPECT_LT(rms_r_deg, 0.024);
}

// Motion blur: the current frame's tracks scatter by a pixel along the
// motion (both images alike), a fifth of a pixel across it, and a fifth of
// the correspondences are wrong. A cut at inlier_px keeps the share of the
// scattered tracks that agrees with a wrong motion; the threshold widened
// from the median error takes them all in (RobustParams::inlier_median_ratio).
TEST(RobustMotion, TracksScatteredAlongABlurAreAllTakenIn) {
  const RectifiedRig rig = test_rig();
  const int trials = 30;
  const RobustParams narrow = RobustParams{}.at_inlier_px();
  double sum2[2] = {0, 0};
  int rejected[2] = {0, 0}, wrong_accepted[2] = {0, 0};
  for (int t = 0; t < trials; ++t) {
    MotionProblem m = motion_problem(rig, 0.0, 0.2, static_cast<std::uint32_t>(200 + t));
    std::mt19937 rng(static_cast<std::uint32_t>(900 + t));
    std::normal_distribution<double> g(0, 1);
    for (StereoCorrespondence& c : m.correspondences) {
      const double along = 1.0 * g(rng);
      c.cur += Eigen::Vector3d(along, 0.2 * g(rng), along);
      c.cur.z() += 0.2 * g(rng);
      ASSERT_TRUE(rig.triangulate(c.cur, c.point_cur));
    }
    for (int k = 0; k < 2; ++k) {
      const RobustParams& params = k == 0 ? RobustParams{} : narrow;
      const RobustMotionEstimate e = estimate_motion_robust(rig, m.correspondences, {Pose::Identity()}, params,
                                                            static_cast<std::uint64_t>(t));
      ASSERT_EQ(e.status, MotionStatus::ok) << "trial " << t;
      sum2[k] += increment(e.T_ref_cur, m.T_ref_cur).head<3>().squaredNorm();
      for (std::size_t i = 0; i < m.outlier.size(); ++i) {
        rejected[k] += !m.outlier[i] && !e.inlier[i];
        wrong_accepted[k] += m.outlier[i] && e.inlier[i];
      }
    }
  }
  const double rms[2] = {std::sqrt(sum2[0] / trials), std::sqrt(sum2[1] / trials)};
  std::printf("[ figures  ] robust motion, 1 px along a blur, 20 %% wrong: RMS error %.2f mm widened, %.2f mm at "
              "inlier_px; right ones rejected %.1f and %.1f, wrong ones taken %.1f and %.1f per trial\n",
              1e3 * rms[0], 1e3 * rms[1], rejected[0] / double(trials), rejected[1] / double(trials),
              wrong_accepted[0] / double(trials), wrong_accepted[1] / double(trials));
  // Measured: 1.41 mm against 1.74 mm, 19.6 right ones rejected per trial
  // against 41.4 (of some 240), no wrong one taken by either.
  EXPECT_LT(rms[0], 0.9 * rms[1]);
  EXPECT_LT(rejected[0], 0.6 * rejected[1]);
  EXPECT_LT(rms[0], 0.0021);
  EXPECT_EQ(wrong_accepted[0], 0);
}

// Scatter as large in every direction is not a blur's (a sharp frame's
// large errors are the view's own, patches turned at the end of a turn):
// the threshold stays at inlier_px, and the estimate is the narrow one.
TEST(RobustMotion, ScatterInEveryDirectionIsNotWidened) {
  const RectifiedRig rig = test_rig();
  const RobustParams narrow = RobustParams{}.at_inlier_px();
  RobustParams ungated;
  ungated.min_elongation = 1.0;
  int widened_ungated = 0;
  for (int t = 0; t < 10; ++t) {
    MotionProblem m = motion_problem(rig, 0.0, 0.2, static_cast<std::uint32_t>(300 + t));
    std::mt19937 rng(static_cast<std::uint32_t>(700 + t));
    std::normal_distribution<double> g(0, 1);
    for (StereoCorrespondence& c : m.correspondences) {
      const double along = 0.8 * g(rng);
      c.cur += Eigen::Vector3d(along, 0.8 * g(rng), along + 0.1 * g(rng));
      ASSERT_TRUE(rig.triangulate(c.cur, c.point_cur));
    }
    const RobustMotionEstimate e = estimate_motion_robust(rig, m.correspondences, {Pose::Identity()},
                                                          RobustParams{}, static_cast<std::uint64_t>(t));
    const RobustMotionEstimate n = estimate_motion_robust(rig, m.correspondences, {Pose::Identity()}, narrow,
                                                          static_cast<std::uint64_t>(t));
    ASSERT_EQ(e.status, MotionStatus::ok) << "trial " << t;
    EXPECT_EQ(e.inliers, n.inliers) << "trial " << t;
    EXPECT_LT(increment(e.T_ref_cur, n.T_ref_cur).norm(), 1e-12) << "trial " << t;
    // The median alone would widen it.
    widened_ungated += estimate_motion_robust(rig, m.correspondences, {Pose::Identity()}, ungated,
                                              static_cast<std::uint64_t>(t)).inliers > n.inliers;
  }
  EXPECT_EQ(widened_ungated, 10);
}

TEST(RobustMotion, TooFewOrOnlyWrongCorrespondencesAreNotMotion) {
  const RectifiedRig rig = test_rig();
  MotionProblem few = motion_problem(rig, 0.0, 0.0, 2);
  few.correspondences.resize(20);  // below min_inliers
  EXPECT_EQ(estimate_motion_robust(rig, few.correspondences, {}, RobustParams{}, 1).status,
            MotionStatus::too_few_points);
  EXPECT_EQ(estimate_motion_robust(rig, {}, {}, RobustParams{}, 1).status, MotionStatus::too_few_points);
  const MotionProblem wrong = motion_problem(rig, 0.0, 1.0, 3);
  const RobustMotionEstimate e = estimate_motion_robust(rig, wrong.correspondences, {Pose::Identity()}, RobustParams{}, 1);
  EXPECT_NE(e.status, MotionStatus::ok);
}

// --- Grid detection, stereo matching and tracking on rendered images ---

struct Rendered {
  std::unique_ptr<synth::SyntheticSource> source;
  Pose T_world_left;      // raw left camera
  cv::Mat left, right;    // rectified
  Pyramid left_pyramid, right_pyramid;
  cv::Mat valid_left, valid_right;
};

cv::Mat valid_mask(const RectificationMaps& maps, bool right, int border) {
  const cv::Mat all(maps.size, CV_8U, cv::Scalar(255));
  const cv::Mat rect = right ? rectify_right(maps, all) : rectify_left(maps, all);
  cv::Mat out;
  cv::erode(rect, out, cv::getStructuringElement(cv::MORPH_RECT, cv::Size(2 * border + 1, 2 * border + 1)),
            cv::Point(-1, -1), 1, cv::BORDER_CONSTANT, cv::Scalar(0));
  return out;
}

Rendered render(const std::string& scenario, double s, double noise, std::uint64_t frame = 3) {
  Rendered r;
  synth::SynthOptions o = test::small_options(scenario, 100, {640, 512});
  o.rig.noise_sigma = noise;
  r.source = std::make_unique<synth::SyntheticSource>(o);
  r.T_world_left = r.source->scenario().T_world_left(s);
  cv::Mat raw_left, raw_right;
  r.source->renderer().render(r.T_world_left, static_cast<std::int64_t>(frame), raw_left, raw_right);
  const RectificationMaps maps = make_rectification_maps(r.source->calibration(), {640, 512});
  r.left = rectify_left(maps, raw_left);
  r.right = rectify_right(maps, raw_right);
  const LkParams pyramid{.max_level = 3, .window_px = 11};
  build_pyramid(r.left, pyramid, r.left_pyramid);
  build_pyramid(r.right, pyramid, r.right_pyramid);
  r.valid_left = valid_mask(maps, false, 12);
  r.valid_right = valid_mask(maps, true, 12);
  return r;
}

TEST(GridDetection, OneCornerPerEmptyCellInsideTheValidImage) {
  const Rendered r = render("promenade", 0.1, 1.0);
  const GridParams grid;
  const double noise = estimate_noise_sigma(r.left, r.valid_left);
  const std::vector<cv::Point2f> all = detect_grid(r.left_pyramid, r.valid_left, {}, grid, noise);
  ASSERT_GT(all.size(), 100u);  // 164 of the 1280 cells here
  const double cw = 640.0 / grid.cells_x, ch = 512.0 / grid.cells_y;
  std::set<int> cells;
  for (const cv::Point2f& p : all) {
    EXPECT_TRUE(cells.insert(static_cast<int>(p.y / ch) * grid.cells_x + static_cast<int>(p.x / cw)).second)
        << "two corners in one cell at " << p;
    EXPECT_NE(r.valid_left.at<unsigned char>(cvRound(p.y), cvRound(p.x)), 0) << p;
  }
  // Cells that hold an existing feature get nothing new.
  const std::vector<cv::Point2f> existing(all.begin(), all.begin() + static_cast<std::ptrdiff_t>(all.size() / 2));
  const std::vector<cv::Point2f> more = detect_grid(r.left_pyramid, r.valid_left, existing, grid, noise);
  std::set<int> taken;
  for (const cv::Point2f& p : existing) taken.insert(static_cast<int>(p.y / ch) * grid.cells_x + static_cast<int>(p.x / cw));
  EXPECT_EQ(more.size(), all.size() - existing.size());
  for (const cv::Point2f& p : more) {
    EXPECT_FALSE(taken.count(static_cast<int>(p.y / ch) * grid.cells_x + static_cast<int>(p.x / cw))) << p;
  }
  // Bands of cell rows together find what one pass finds, in either pass.
  for (const GridPass pass : {GridPass::clear, GridPass::weak}) {
    const std::vector<cv::Point2f> whole = detect_grid(r.left_pyramid, r.valid_left, {}, grid, noise, pass);
    std::vector<cv::Point2f> banded;
    for (int band = 0; band < 4; ++band) {
      const auto part =
          detect_grid(r.left_pyramid, r.valid_left, {}, grid, noise, pass, cv::Range(band * 8, band * 8 + 8));
      banded.insert(banded.end(), part.begin(), part.end());
    }
    auto key = [](const cv::Point2f& p) { return std::make_pair(p.y, p.x); };
    std::vector<std::pair<float, float>> a, b;
    for (const auto& p : whole) a.push_back(key(p));
    for (const auto& p : banded) b.push_back(key(p));
    std::sort(a.begin(), a.end());
    std::sort(b.begin(), b.end());
    EXPECT_EQ(a, b);
    EXPECT_FALSE(a.empty());
  }
}

TEST(GridDetection, NoiseIsMeasuredAndAloneGivesNoCorner) {
  const cv::Mat valid(512, 640, CV_8U, cv::Scalar(255));
  for (const double sigma : {1.0, 2.0, 4.0}) {
    cv::Mat noise(512, 640, CV_32F), image;
    cv::RNG(7).fill(noise, cv::RNG::NORMAL, 128.0, sigma);
    noise.convertTo(image, CV_8U);
    const double measured = estimate_noise_sigma(image, valid);
    EXPECT_NEAR(measured, sigma, 0.1 * sigma + 0.1) << "sigma " << sigma;
    Pyramid pyramid;
    build_pyramid(image, LkParams{.max_level = 3, .window_px = 11}, pyramid);
    const auto clear = detect_grid(pyramid, valid, {}, GridParams{}, measured, GridPass::clear);
    const auto weak = detect_grid(pyramid, valid, {}, GridParams{}, measured, GridPass::weak);
    std::printf("[ figures  ] noise %.1f: measured %.3f, %zu clear and %zu weak corners of 1280 cells\n", sigma,
                measured, clear.size(), weak.size());
    EXPECT_LT(clear.size(), 13u) << "sigma " << sigma;  // under 1 % of the cells
    EXPECT_LT(weak.size(), 13u) << "sigma " << sigma;
  }
  // A flat image is flat: no noise, no corner.
  const cv::Mat flat(512, 640, CV_8U, cv::Scalar(128));
  EXPECT_LT(estimate_noise_sigma(flat, valid), 0.1);
}

TEST(RectifiedStereo, MatchesHaveTheTrueDisparityAndRespectTheRange) {
  const Rendered r = render("promenade", 0.1, 0.0);
  const RectifiedRig rig = RectifiedRig::from(r.source->calibration());
  const std::vector<cv::Point2f> points =
      detect_grid(r.left_pyramid, r.valid_left, {}, GridParams{}, estimate_noise_sigma(r.left, r.valid_left));
  const CheckParams checks;
  const LkParams lk{.max_level = 1, .window_px = 11, .max_iterations = 15, .epsilon_px = 0.02, .max_error = std::nullopt};
  const double offset = rig.cx - rig.cx_right;
  const double d_min = rig.disparity_at_depth(checks.max_depth_m) + offset;
  const double d_max = rig.disparity_at_depth(checks.min_depth_m) + offset;
  const FlowResult match = match_stereo_rectified(r.left_pyramid, r.right_pyramid, points, d_min, d_max, checks, lk,
                                                  r.valid_right);
  std::vector<double> errors, signed_errors, rows;
  std::vector<double> true_disparity(points.size(), 0);
  for (std::size_t i = 0; i < points.size(); ++i) {
    const double z = r.source->renderer().depth_rectified(r.T_world_left, points[i]);
    true_disparity[i] = rig.disparity_at_depth(z) + offset;
    if (!match.ok[i]) continue;
    signed_errors.push_back((points[i].x - match.points[i].x) - true_disparity[i]);
    errors.push_back(std::abs(signed_errors.back()));
    rows.push_back(std::abs(points[i].y - match.points[i].y));
  }
  ASSERT_GT(errors.size(), points.size() * 6 / 10) << "matched " << errors.size() << " of " << points.size();
  std::printf("[ figures  ] rectified stereo: |error| median %.4f px, 90th %.4f px, signed median %.4f px, "
              "%zu of %zu matched\n",
              median(errors), quantile(errors, 0.9), median(signed_errors), errors.size(), points.size());
  // Measured 0.082 px and 0.29 px (corners at depth edges are among them), plus half.
  EXPECT_LT(median(errors), 0.12);
  EXPECT_LT(quantile(errors, 0.9), 0.45);
  EXPECT_LE(*std::max_element(rows.begin(), rows.end()), checks.row_px);
  // A range that excludes the near half of the scene: none of those matched.
  const double cut = median(true_disparity);
  const FlowResult far = match_stereo_rectified(r.left_pyramid, r.right_pyramid, points, d_min, cut, checks, lk,
                                                r.valid_right);
  for (std::size_t i = 0; i < points.size(); ++i) {
    if (!far.ok[i]) continue;
    EXPECT_LE(points[i].x - far.points[i].x, cut + 1e-3);
  }
}

TEST(CheckedTracking, TracksLandOnTheTrueProjectionAndBadOnesAreRejected) {
  // The rig 0.15 m further down the hall: where each keyframe point is now
  // follows from its true depth and the true motion.
  const Rendered a = render("line", 0.10, 1.0, 3);
  Rendered b = render("line", 0.1075, 1.0, 4);
  const RectifiedRig rig = RectifiedRig::from(a.source->calibration());
  const Pose T_left_rect = a.source->renderer().T_left_rect();
  const Pose T_b_a = (b.T_world_left * T_left_rect).inverse() * (a.T_world_left * T_left_rect);
  const std::vector<cv::Point2f> points =
      detect_grid(a.left_pyramid, a.valid_left, {}, GridParams{}, estimate_noise_sigma(a.left, a.valid_left));
  std::vector<cv::Point2f> truth, guesses, kept;
  std::vector<float> scales;
  for (const cv::Point2f& p : points) {
    const double z = a.source->renderer().depth_rectified(a.T_world_left, p);
    if (!std::isfinite(z)) continue;
    const Eigen::Vector3d x((p.x - rig.cx) * z / rig.fx, (p.y - rig.cy) * z / rig.fy, z);
    const Eigen::Vector3d q = T_b_a * x;
    const StereoObservation o = rig.project(q);
    kept.push_back(p);
    truth.emplace_back(static_cast<float>(o.x()), static_cast<float>(o.y()));
    guesses.push_back(truth.back() + cv::Point2f(1.2f, -0.8f));  // a prediction a pixel or so off
    scales.push_back(static_cast<float>(z / q.z()));
  }
  const LkParams lk{.max_level = 3, .window_px = 11, .max_iterations = 10, .epsilon_px = 0.01, .max_error = std::nullopt};
  const FlowResult flow = track_checked(a.left_pyramid, b.left_pyramid, kept, guesses, lk, 0.6, b.valid_left, scales);
  std::vector<double> errors;
  int outside_accepted = 0;
  for (std::size_t i = 0; i < kept.size(); ++i) {
    const bool inside = truth[i].x >= 0 && truth[i].y >= 0 && truth[i].x < 640 && truth[i].y < 512;
    if (!flow.ok[i]) continue;
    if (!inside) {
      ++outside_accepted;
      continue;
    }
    errors.push_back(cv::norm(flow.points[i] - truth[i]));
  }
  ASSERT_GT(errors.size(), kept.size() / 2) << "tracked " << errors.size() << " of " << kept.size();
  std::printf("[ figures  ] checked tracking: median %.4f px, 90th %.4f px, %zu of %zu tracked\n", median(errors),
              quantile(errors, 0.9), errors.size(), kept.size());
  // Measured 0.106 px and 0.49 px at sensor noise 1, plus half.
  EXPECT_LT(median(errors), 0.16);
  EXPECT_LT(quantile(errors, 0.9), 0.73);
  EXPECT_EQ(outside_accepted, 0) << "a track whose point left the image was accepted";
  // Guesses far off with no pyramid to pull them back: the round trip rejects them.
  std::vector<cv::Point2f> lost = truth;
  for (cv::Point2f& g : lost) g += cv::Point2f(9.0f, 7.0f);
  const LkParams flat{.max_level = 0, .window_px = 11, .max_iterations = 10, .epsilon_px = 0.01, .max_error = std::nullopt};
  const FlowResult far = track_checked(a.left_pyramid, b.left_pyramid, kept, lost, flat, 0.6, b.valid_left);
  int wrong_accepted = 0;
  for (std::size_t i = 0; i < kept.size(); ++i) {
    if (far.ok[i] && cv::norm(far.points[i] - truth[i]) > 1.0) ++wrong_accepted;
  }
  // Measured 14 of 387 (repeated texture brings a few back), plus half.
  std::printf("[ figures  ] checked tracking from 11 px off without a pyramid: %d of %zu accepted wrong\n",
              wrong_accepted, kept.size());
  EXPECT_LT(wrong_accepted, static_cast<int>(0.055 * static_cast<double>(kept.size()))) << "of " << kept.size();
}

// Two pyramids hold the same when every level's image and derivatives are
// equal, bit for bit.
bool same_pyramid(const Pyramid& a, const Pyramid& b) {
  if (a.levels.size() != b.levels.size() || a.max_level != b.max_level) return false;
  for (std::size_t k = 0; k < a.levels.size(); ++k) {
    const cv::Mat& x = a.levels[k];
    const cv::Mat& y = b.levels[k];
    if (x.size() != y.size() || x.type() != y.type()) return false;
    for (int r = 0; r < x.rows; ++r)
      if (std::memcmp(x.ptr(r), y.ptr(r), x.cols * x.elemSize()) != 0) return false;
  }
  return true;
}

TEST(CheckedTracking, AFramesPyramidWithoutItsDerivativesTracksTheSameBitForBit) {
  // A frame's pyramid is the target of its tracks and the source only of
  // their way back, at its base level: built without its derivatives (their
  // buffers holding anything, as reused ones do), with those of the patches
  // the way back reads filled in, every track ends exactly where it ends
  // with all of them; completed, the pyramid is the full one.
  const Rendered a = render("line", 0.10, 1.0, 3);
  const Rendered b = render("line", 0.1075, 1.0, 4);
  // The odometer's pyramids: its largest window's margin.
  const LkParams built{.max_level = 3, .window_px = 21};
  Pyramid from, full, partial;
  build_pyramid(a.left, built, from);
  build_pyramid(b.left, built, full);
  build_pyramid(b.left, built, partial);
  build_pyramid_images(b.left, built, partial);
  ASSERT_FALSE(partial.complete);
  for (int k = 0; k <= partial.max_level; ++k) partial.levels[2 * k + 1].setTo(cv::Scalar::all(1234));
  std::vector<cv::Point2f> points =
      detect_grid(from, a.valid_left, {}, GridParams{}, estimate_noise_sigma(a.left, a.valid_left));
  ASSERT_GT(points.size(), 100u);
  // And some near the edges, whose windows reach past the image.
  for (const cv::Point2f p : {cv::Point2f(2.5f, 3.25f), cv::Point2f(636.7f, 508.1f), cv::Point2f(1.0f, 250.0f),
                              cv::Point2f(320.0f, 510.5f)})
    points.push_back(p);
  std::vector<cv::Point2f> guesses;
  std::vector<float> scales;
  for (const cv::Point2f& p : points) {
    guesses.push_back(p + cv::Point2f(-3.1f, 1.7f));
    scales.push_back(1.0f + 0.02f * static_cast<float>(guesses.size() % 3));
  }
  const cv::Mat everywhere(b.left.size(), CV_8U, cv::Scalar(255));
  for (const int window : {11, 21}) {
    const LkParams lk{.max_level = 3, .window_px = window, .max_iterations = 10, .epsilon_px = 0.01};
    const FlowResult expected = track_checked(from, full, points, guesses, lk, 0.6, everywhere, scales);
    // One whose buffers were another's, one made afresh.
    Pyramid fresh;
    build_pyramid_images(b.left, built, fresh);
    int tracked = 0, differ = 0;
    for (Pyramid* to : {&partial, &fresh}) {
      const FlowResult got = track_checked(from, *to, points, guesses, lk, 0.6, everywhere, scales);
      ASSERT_EQ(got.points.size(), expected.points.size());
      for (std::size_t i = 0; i < points.size(); ++i) {
        tracked += to == &partial && expected.ok[i] != 0;
        differ += got.ok[i] != expected.ok[i] ||
                  std::memcmp(&got.points[i], &expected.points[i], sizeof(cv::Point2f)) != 0;
      }
    }
    std::printf("[ figures  ] window %d: %d of %zu tracked, %d differ\n", window, tracked, points.size(), differ);
    EXPECT_GT(tracked, static_cast<int>(points.size() / 2));
    EXPECT_EQ(differ, 0) << "window " << window;
  }
  // Not a source at its upper levels until completed.
  Pyramid target = full;
  const LkParams lk{.max_level = 3, .window_px = 11, .max_iterations = 10, .epsilon_px = 0.01};
  EXPECT_THROW(track_checked(partial, target, points, points, lk, 0.6, everywhere), std::logic_error);
  complete_derivatives(partial);
  EXPECT_TRUE(partial.complete);
  EXPECT_TRUE(same_pyramid(partial, full));
  EXPECT_FALSE(same_pyramid(partial, from));
}


// A systematic sub-pixel error of the disparity is a scale error of every
// step (0.05 px at 20 px is 0.25 %). Planes rendered with their exact depth:
// the walls of a box room, seen frontally from several places; the matches'
// signed disparity error is averaged per tenth of a pixel of the true
// disparity's fraction, where pixel locking would show as a pattern.
TEST(RectifiedStereo, NoDisparityBiasAtAnySubpixelOffset) {
  for (const synth::Surface surface : {synth::Surface::patterned, synth::Surface::plaster}) {
    synth::Scene scene;
    scene.room = {Eigen::Vector3d(-3.0, -2.0, -1.0), Eigen::Vector3d(3.0, 2.0, 6.0), {}};
    synth::Material m;
    m.surface = surface;
    m.seed = 11;
    if (surface == synth::Surface::plaster) m.contrast = 0.05f, m.tile_m = 0.25f;
    scene.materials = {m};
    synth::RigOptions options;
    options.size = {640, 512};
    options.noise_sigma = surface == synth::Surface::plaster ? 2.0 : 1.0;
    options.exposure_variation = 0.0;
    const synth::Renderer renderer(scene, options, 5);
    const RectifiedRig rig = RectifiedRig::from(renderer.calibration());
    const RectificationMaps maps = make_rectification_maps(renderer.calibration(), options.size);
    const cv::Mat valid_left = valid_mask(maps, false, 12), valid_right = valid_mask(maps, true, 12);
    const KeyframeParams kp;
    const double offset = rig.cx - rig.cx_right;
    const double d_min = rig.disparity_at_depth(kp.checks.max_depth_m) + offset;
    const double d_max = rig.disparity_at_depth(kp.checks.min_depth_m) + offset;
    constexpr int kBins = 10;
    std::vector<double> bin_errors[kBins];
    std::vector<double> all;
    for (int place = 0; place < 12; ++place) {
      // From 4.5 m to 1 m before the end wall, looking at it; disparities 8 to 47 px.
      const Pose T_world_left = test::make_pose(Eigen::Vector3d(0.02 * (place % 3), 0.1 * std::sin(place), 0.0),
                                                Eigen::Vector3d(0.15 * std::sin(place), 0.1 * (place % 3), place * 0.3));
      cv::Mat raw_left, raw_right;
      renderer.render(T_world_left, place, raw_left, raw_right);
      const cv::Mat left = rectify_left(maps, raw_left), right = rectify_right(maps, raw_right);
      Pyramid lp, rp;
      build_pyramid(left, LkParams{.max_level = 3, .window_px = 11}, lp);
      build_pyramid(right, LkParams{.max_level = 3, .window_px = 11}, rp);
      // What the odometer's keyframe takes: clear corners, and if they are
      // too few the weak texture of the cells still empty.
      const double noise = estimate_noise_sigma(left, valid_left);
      std::vector<cv::Point2f> points = detect_grid(lp, valid_left, {}, kp.grid, noise, GridPass::clear);
      const std::size_t clear = points.size();
      if (static_cast<int>(clear) < kp.grid.weak_below) {
        const auto weak = detect_grid(lp, valid_left, points, kp.grid, noise, GridPass::weak);
        points.insert(points.end(), weak.begin(), weak.end());
      }
      if (surface == synth::Surface::plaster) {
        EXPECT_LT(clear, 100u) << "place " << place;  // plaster has few clear corners ...
        EXPECT_GT(points.size(), 500u) << "place " << place;  // ... and weak texture in most cells
      }
      const FlowResult match =
          match_stereo_rectified(lp, rp, points, d_min, d_max, kp.checks, kp.stereo, valid_right);
      for (std::size_t i = 0; i < points.size(); ++i) {
        if (!match.ok[i]) continue;
        // On one plane only: the same depth slope on both sides of the point.
        const cv::Point2f p = points[i];
        const double z = renderer.depth_rectified(T_world_left, p);
        const double zl = renderer.depth_rectified(T_world_left, p - cv::Point2f(8, 0));
        const double zr = renderer.depth_rectified(T_world_left, p + cv::Point2f(8, 0));
        const double zu = renderer.depth_rectified(T_world_left, p - cv::Point2f(0, 8));
        const double zd = renderer.depth_rectified(T_world_left, p + cv::Point2f(0, 8));
        if (!std::isfinite(zl + zr + zu + zd) || std::abs(zl + zr - 2 * z) > 1e-3 * z ||
            std::abs(zu + zd - 2 * z) > 1e-3 * z)
          continue;
        const double truth = rig.disparity_at_depth(z) + offset;
        const double error = (p.x - match.points[i].x) - truth;
        const double fraction = truth - std::floor(truth);
        bin_errors[std::min(kBins - 1, static_cast<int>(fraction * kBins))].push_back(error);
        all.push_back(error);
      }
    }
    const char* name = surface == synth::Surface::plaster ? "plaster" : "patterned";
    ASSERT_GT(all.size(), 2000u) << name;
    // Plaster's matches are four times noisier than the pattern's: there a
    // tenth's mean is held to 0.02 px plus three of its standard errors, and
    // the mean of all of them to 0.02 px.
    const bool noisy = surface == synth::Surface::plaster;
    std::string line;
    for (int b = 0; b < kBins; ++b) {
      ASSERT_GT(bin_errors[b].size(), 100u) << name << " bin " << b;
      double sum = 0, sum2 = 0;
      for (double e : bin_errors[b]) sum += e, sum2 += e * e;
      const double count = static_cast<double>(bin_errors[b].size());
      const double mean = sum / count;
      const double standard_error = std::sqrt(std::max(0.0, sum2 / count - mean * mean) / count);
      EXPECT_LT(std::abs(mean), 0.02 + (noisy ? 3.0 * standard_error : 0.0))
          << name << ", true disparities " << b << "/10 to " << b + 1 << "/10 past a whole pixel";
      char text[32];
      std::snprintf(text, sizeof text, " %+.4f", mean);
      line += text;
    }
    double total = 0;
    for (double e : all) total += e;
    EXPECT_LT(std::abs(total / static_cast<double>(all.size())), 0.02) << name;
    std::printf("[ figures  ] disparity bias, %s: %zu matches on planes, mean error by tenth of a pixel:%s px; "
                "mean %+.4f px, |error| median %.3f px\n",
                name, all.size(), line.c_str(), total / static_cast<double>(all.size()), [&] {
                  std::vector<double> a;
                  for (double e : all) a.push_back(std::abs(e));
                  return median(a);
                }());
  }
}

}  // namespace
}  // namespace vodom
