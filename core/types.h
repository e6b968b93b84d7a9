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
