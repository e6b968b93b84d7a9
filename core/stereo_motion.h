// Motion of a rectified stereo rig from point correspondences, judged by
// reprojection error in pixels: RANSAC around Horn's 3-point solution, then a
// Gauss-Newton refinement with a Huber loss over both images of both frames.
//
// Reprojection error is where stereo measurements are Gaussian: a disparity
// error of a fraction of a pixel moves a far point by metres along its ray,
// which a 3D residual (and the thesis' 1/z^2 weight) only approximates.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <vector>

#include "core/calibration.h"
#include "core/motion.h"
#include "core/params.h"
#include "core/types.h"

namespace vodom {

// A point seen by a rectified pair: left column, common row, right column.
using StereoObservation = Eigen::Vector3d;  // (u_left, v, u_right)

// The rectified rig: one focal length, the principal points of both rectified
// cameras (they share the row), and the baseline.
struct RectifiedRig {
  double fx = 1, fy = 1, cx = 0, cy = 0, cx_right = 0, baseline_m = 0.1;

  static RectifiedRig from(const StereoCalibration& calibration);

  // Disparity of a point at the principal point's offset: u_left - u_right - (cx - cx_right).
  double disparity(const StereoObservation& o) const { return o.x() - o.z() - (cx - cx_right); }
  double disparity_at_depth(double z_m) const { return fx * baseline_m / z_m; }
  StereoObservation project(const Eigen::Vector3d& p) const;
  // d(u_left, v, u_right) / d(x, y, z) at p.
  Eigen::Matrix3d project_jacobian(const Eigen::Vector3d& p) const;
  // False when the disparity is not positive.
  bool triangulate(const StereoObservation& o, Eigen::Vector3d& point) const;
};

// The cross-product matrix: skew(a) * b = a x b.
Eigen::Matrix3d skew(const Eigen::Vector3d& v);
// The rigid motion of a small increment (translation, rotation vector), as
// the Gauss-Newton steps here apply it: T <- se3_step(delta) * T.
Pose se3_step(const Eigen::Matrix<double, 6, 1>& delta);

using Matrix36 = Eigen::Matrix<double, 3, 6>;
// How the stereo projection of a point moves with an increment of the pose
// that maps it into the camera, T <- se3_step(delta) * T, at delta = 0:
// d project(se3_step(delta) * q) / d delta, with q = T * x the point in the
// camera. The motion estimate and the bundle adjustment both linearise
// with it.
Matrix36 pose_jacobian(const RectifiedRig& rig, const Eigen::Vector3d& q);
// The same for the inverse pose: d project((se3_step(delta) * T)^-1 * p) / d delta
// at delta = 0 (the current frame's point seen from the reference), with R
// the rotation of T and s = T^-1 * p.
Matrix36 inverse_pose_jacobian(const RectifiedRig& rig, const Eigen::Matrix3d& R, const Eigen::Vector3d& p,
                               const Eigen::Vector3d& s);

// One feature seen in the reference frame and in the current frame.
struct StereoCorrespondence {
  StereoObservation ref, cur;
  Eigen::Vector3d point_ref, point_cur;  // triangulated in each frame
  // Information of its measurements relative to RobustParams::pixel_sigma's
  // (a feature matched k times less precisely: 1 / k^2).
  double weight = 1.0;
};

struct RobustMotionEstimate {
  MotionStatus status = MotionStatus::too_few_points;
  Pose T_ref_cur = Pose::Identity();  // p_ref = T_ref_cur * p_cur
  std::vector<unsigned char> inlier;  // per correspondence
  int inliers = 0;
  double rms_px = 0.0;  // reprojection error of the inliers, per coordinate
  // 1-sigma uncertainty from the Gauss-Newton normal equations, assuming
  // RobustParams::pixel_sigma per coordinate.
  double translation_sigma_m = 0.0;
  double rotation_sigma_deg = 0.0;
  // The covariance itself, of an increment xi of the current frame's pose
  // in the reference: T_ref_cur = T_ref_cur_estimate * exp(xi).
  Matrix6 covariance = Matrix6::Zero();
  double median_depth_m = 0.0;  // of the inliers, in the reference frame
};

// `hypotheses` (e.g. the prediction, the identity) are scored alongside the
// random samples; `seed` makes the sampling reproducible.
RobustMotionEstimate estimate_motion_robust(const RectifiedRig& rig,
                                            const std::vector<StereoCorrespondence>& correspondences,
                                            const std::vector<Pose>& hypotheses, const RobustParams& params,
                                            std::uint64_t seed);

}  // namespace vodom
