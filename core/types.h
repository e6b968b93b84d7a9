// Small value types shared by every layer: stereo frames, poses, time stamps.
#pragma once

#include <Eigen/Geometry>
#include <cstdint>
#include <opencv2/core.hpp>
#include <vector>

namespace vodom {

// A rigid transform. Names say which frame maps to which: T_a_b takes points
// expressed in frame b into frame a (p_a = T_a_b * p_b).
using Pose = Eigen::Isometry3d;

// Covariances of poses, ordered (translation, rotation vector): metres and radians.
using Matrix6 = Eigen::Matrix<double, 6, 6>;

// The adjoint of a pose for increments (translation, rotation):
// T * exp(xi) * T^-1 = exp(adjoint(T) * xi).
inline Matrix6 adjoint(const Pose& T) {
  const Eigen::Matrix3d R = T.linear();
  const Eigen::Vector3d t = T.translation();
  Eigen::Matrix3d t_cross;
  t_cross << 0, -t.z(), t.y(), t.z(), 0, -t.x(), -t.y(), t.x(), 0;
  Matrix6 A = Matrix6::Zero();
  A.topLeftCorner<3, 3>() = R;
  A.topRightCorner<3, 3>() = t_cross * R;
  A.bottomRightCorner<3, 3>() = R;
  return A;
}

// A covariance of an increment in pose a's own frame, as that of pose b =
// a * T_a_b in b's own frame (to first order; a's uncertainty alone).
inline Matrix6 covariance_carried(const Pose& T_a_b, const Matrix6& of_a) {
  const Matrix6 carry = adjoint(T_a_b.inverse(Eigen::Isometry));
  return carry * of_a * carry.transpose();
}

// A covariance of an increment in the pose's own frame (T = estimate *
// exp(xi)) as the covariance of (position, rotation) errors along the axes of
// the frame the pose is expressed in: p = p_estimate + dp, R = exp(dtheta) *
// R_estimate. To first order dp = R xi_t and dtheta = R xi_r.
inline Matrix6 covariance_on_fixed_axes(const Pose& T, const Matrix6& own_frame) {
  Matrix6 J = Matrix6::Zero();
  J.topLeftCorner<3, 3>() = T.linear();
  J.bottomRightCorner<3, 3>() = T.linear();
  return J * own_frame * J.transpose();
}

// Two images taken at (nearly) the same instant. Time stamps are integer
// nanoseconds on the source's own clock; index is the source's frame number.
struct StereoFrame {
  std::int64_t index = 0;
  std::int64_t t_ns = 0;        // left image
  std::int64_t t_ns_right = 0;  // right image (skew = t_ns_right - t_ns)
  cv::Mat left;                 // raw (distorted) or already rectified, grey or colour, 8 or 16 bit
  cv::Mat right;
  // The first frame after a gap in the stream (a camera was gone): the
  // odometer starts a new segment from its last pose instead of matching
  // against frames from before the gap.
  bool discontinuity = false;
};

// A pose at a time: trajectories, ground truth.
struct StampedPose {
  std::int64_t t_ns = 0;  // KITTI files carry no time: the frame number is stored instead
  Pose T = Pose::Identity();
};
using Trajectory = std::vector<StampedPose>;

// Division rather than a product with 1e-9, so that 3750000000 ns reads 3.75.
inline double seconds(std::int64_t t_ns) { return static_cast<double>(t_ns) / 1e9; }

}  // namespace vodom
