// Windowed bundle adjustment: the poses of the last few keyframes and the
// points they share, refined together on stereo reprojection error with a
// Huber loss (Levenberg-Marquardt, points eliminated by the Schur complement).
//
// Written here rather than with Ceres: the problem is always a handful of
// poses and a few hundred points, solved on the odometry's hot path at every
// keyframe, where the 6x6-block structure solves in well under a millisecond
// and building a general solver's problem each time would cost more than the
// solve.
#pragma once

#include <Eigen/Core>
#include <vector>

#include "core/stereo_motion.h"
#include "core/types.h"

namespace vodom {

struct BundleObservation {
  int keyframe = 0;  // index into BundleProblem::T_origin_kf
  int point = 0;     // index into BundleProblem::points
  StereoObservation observation;
  // Information relative to an observation of the loss's unit noise: its
  // residual counts as sqrt(weight) times its pixels.
  double weight = 1.0;
};

struct BundleProblem {
  std::vector<Pose> T_origin_kf;
  std::vector<Eigen::Vector3d> points;  // origin frame
  std::vector<BundleObservation> observations;
  int fixed = 1;  // the first `fixed` keyframes are held (they anchor the window)
};

struct BundleReport {
  int iterations = 0;
  double initial_rms_px = 0, final_rms_px = 0;  // per coordinate, over all observations
  bool improved = false;
};

// Refines the free poses and all points in place. Points seen by fewer than
// two keyframes do not couple poses and are left out.
BundleReport bundle_adjust(const RectifiedRig& rig, BundleProblem& problem, int iterations, double huber_px);

// The information of the free poses at the problem's current state, the
// points marginalised: the reduced normal matrix (6 per free keyframe, in
// keyframe order, per pixel² of observation noise). With observation noise
// of sigma pixels per coordinate, sigma² times its inverse is the
// covariance of the increments delta of T_kf_origin (T <- se3_step(delta) * T).
Eigen::MatrixXd bundle_information(const RectifiedRig& rig, const BundleProblem& problem, double huber_px);

}  // namespace vodom
