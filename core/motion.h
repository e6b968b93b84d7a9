// Motion between two 3D point sets: Horn's closed-form absolute orientation,
// the thesis' depth-weighted translation and its one-pass outlier rejection.
#pragma once

#include <Eigen/Core>
#include <optional>
#include <vector>

#include "core/params.h"
#include "core/types.h"

namespace vodom {

// The rigid transform T minimising sum |to_i - T * from_i|^2 (Horn 1987, unit
// quaternions). Empty when there are fewer than 3 points or they are collinear
// (or coincident): the rotation is then not determined.
std::optional<Pose> horn(const std::vector<Eigen::Vector3d>& from, const std::vector<Eigen::Vector3d>& to);

// Translation for a fixed rotation R: the mean of to_i - R from_i, weighted by
// `weights` (all 1 when empty).
Eigen::Vector3d weighted_translation(const Eigen::Matrix3d& R, const std::vector<Eigen::Vector3d>& from,
                                     const std::vector<Eigen::Vector3d>& to,
                                     const std::vector<double>& weights);

// Why a motion estimate failed: too few points to start from; too few of
// them agreeing on one motion; an estimate too uncertain to use (the keyframe
// method's limit on its 1-sigma); a geometry that fixes no motion at all.
enum class MotionStatus { ok, too_few_points, too_few_inliers, uncertain, degenerate };
const char* to_string(MotionStatus status);

struct MotionEstimate {
  MotionStatus status = MotionStatus::too_few_points;
  // Maps points of the current frame into the previous one:
  // p_prev = T_prev_cur * p_cur.
  Pose T_prev_cur = Pose::Identity();
  std::vector<unsigned char> inlier;  // per input point
  int inliers = 0;
  double residual_rms_m = 0.0;  // over the inliers, after the final solve
};

// Pose accumulation: T_origin_cur = T_origin_prev * T_prev_cur.
inline Pose accumulate(const Pose& T_origin_prev, const Pose& T_prev_cur) {
  return T_origin_prev * T_prev_cur;
}

// The thesis' estimator: Horn; translation from depth-weighted per-point
// translations; drop points whose squared residual exceeds outlier_factor times
// the mean; solve again on the rest.
MotionEstimate estimate_motion(const std::vector<Eigen::Vector3d>& points_prev,
                               const std::vector<Eigen::Vector3d>& points_cur, const MotionParams& params);

}  // namespace vodom
