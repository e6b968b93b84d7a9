// Accuracy of an estimated trajectory against ground truth: KITTI segment
// errors, ATE after SE(3) alignment, RPE, end-point and final rotation error.
#pragma once

#include <cstdint>
#include <vector>

#include "core/types.h"

namespace vodom {

// Pairs each estimated pose with the ground truth at the same time. Ground
// truth is interpolated (linear in position, slerp in rotation) between its
// neighbours when both lie within `max_gap_ns`; estimates outside are dropped.
struct Association {
  std::vector<Pose> groundtruth;
  std::vector<Pose> estimate;
  std::vector<std::int64_t> t_ns;
  int dropped = 0;
};
Association associate_by_time(const Trajectory& groundtruth, const Trajectory& estimate,
                              std::int64_t max_gap_ns);
// KITTI files: pose i with pose i; the shorter length decides.
Association associate_by_index(const Trajectory& groundtruth, const Trajectory& estimate);

struct SegmentError {
  double length_m = 0;
  int count = 0;
  double translation_pct = 0;     // mean |t_err| / length
  double rotation_deg_per_m = 0;  // mean angle(R_err) / length
};

struct Evaluation {
  int poses = 0;
  double path_length_m = 0;           // of the ground truth
  double ate_rmse_m = 0;              // after the best rigid (no scale) alignment, Umeyama
  double rpe_translation_rmse_m = 0;  // frame-to-frame
  double rpe_rotation_rmse_deg = 0;
  std::vector<SegmentError> segments;  // per length; empty when the path is too short
  double translation_error_pct = 0;    // over all segments (KITTI's figure)
  double rotation_error_deg_per_m = 0;
  double end_error_m = 0;    // both trajectories relative to their first pose
  double end_error_pct = 0;  // of the path length (0 when the path is shorter than 1 mm)
  double end_rotation_deg = 0;
  double max_drift_m = 0;  // largest position error along the way, relative frames
};

// KITTI's 100..800 m when the path allows, else eight lengths on a 1-2-5
// ladder up to 80 % of the path; none below 1 m of path.
std::vector<double> default_segment_lengths(double path_length_m);

// Evaluates index-aligned poses; `lengths` empty selects default_segment_lengths.
Evaluation evaluate(const std::vector<Pose>& groundtruth, const std::vector<Pose>& estimate,
                    std::vector<double> lengths = {});

// Between two poses at s in [0, 1]: linear in position, SLERP in rotation.
Pose interpolate(const Pose& a, const Pose& b, double s);

double rotation_angle_deg(const Eigen::Matrix3d& R);

// The q-quantile (0..1) of `values` by the nearest-rank rule; 0 when empty.
double percentile(std::vector<double> values, double q);

}  // namespace vodom
