// Accuracy of an estimated trajectory against ground truth: KITTI segment
// errors, ATE after SE(3) alignment, RPE, end-point and final rotation error,
// and the error at every scan station.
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

// What standing still is: no step longer than `step_m` nor turning more
// than `step_deg`, for at least `min_frames` poses. The defaults are a
// rendered truth's (exactly still); stillness_at is a recorded one's.
struct Stillness {
  double step_m = 1e-9;
  double step_deg = 1e-6;
  std::size_t min_frames = 5;
};
// A recorded truth at `fps` frames a second: under a millimetre and a tenth
// of a degree a frame, for a second or more (at least two steps).
Stillness stillness_at(double fps);

// A scan station: the poses [first, last] over which the ground truth
// stands still: where the scanner stood for a scan.
struct StationSpan {
  std::size_t first = 0, last = 0;
};
std::vector<StationSpan> find_stations(const std::vector<Pose>& groundtruth, const Stillness& still = {});

// The estimate at a station, both trajectories relative to their first pose.
struct StationError {
  std::size_t first = 0, last = 0;  // of the poses compared
  // The largest over its poses: how far from the truth a scan placed by any
  // of them lies.
  double position_m = 0, rotation_deg = 0;
  // From the previous station's last pose to this one's, in a straight line:
  // the truth's distance, and how much longer the estimate's is, in per
  // cent (0 for the first station, and where the truth's is under 1 mm).
  double walk_m = 0, walk_error_pct = 0;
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
  std::vector<StationError> stations;  // in order; empty where the truth never stands still
};

// KITTI's 100..800 m when the path allows, else eight lengths on a 1-2-5
// ladder up to 80 % of the path; none below 1 m of path.
std::vector<double> default_segment_lengths(double path_length_m);

// Evaluates index-aligned poses; `lengths` empty selects default_segment_lengths;
// the stations are where the truth stands still as `still` says.
Evaluation evaluate(const std::vector<Pose>& groundtruth, const std::vector<Pose>& estimate,
                    std::vector<double> lengths = {}, const Stillness& still = {});

// Between two poses at s in [0, 1]: linear in position, SLERP in rotation.
Pose interpolate(const Pose& a, const Pose& b, double s);

double rotation_angle_deg(const Eigen::Matrix3d& R);

// The q-quantile (0..1) of `values` by the nearest-rank rule; 0 when empty.
double percentile(std::vector<double> values, double q);

}  // namespace vodom
