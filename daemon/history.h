// The poses of the last minutes, for "the pose at time t" and for snapshots
// at rest: one sample per processed frame with its three time stamps. Pure
// data: the pipeline adds, the server asks; the caller locks.
#pragma once

#include <cstdint>
#include <deque>
#include <string>
#include <vector>
#include <variant>

#include "core/odometer.h"
#include "core/types.h"

namespace vodom {

struct PoseSample {
  std::int64_t frame = 0;
  std::int64_t t_source_ns = 0, t_monotonic_ns = 0, t_wall_ns = 0;
  TrackingState tracking = TrackingState::initializing;
  // The first frame after a gap or a restart, or one the odometer
  // relocalized or that closed a loop (its pose jumped to a place it
  // recognised).
  bool segment_start = false;
  int segment = 0;  // the odometer's (Latest::segment)
  std::int64_t epoch = 0;
  Pose T_origin_cam = Pose::Identity();
  Pose T_scanner = Pose::Identity();
  std::optional<Matrix6> covariance;  // of T_scanner, as Latest's
  Pose T_correction = Pose::Identity();  // as Latest's
  std::uint64_t keyframe = 0;            // as Latest's
  Pose T_kf_cam = Pose::Identity();
  std::optional<Matrix6> covariance_kf_cam;
};

// Which of a sample's stamps a time refers to (docs/api.md, `pose`).
enum class TimeBase { source, monotonic, wall };
const char* to_string(TimeBase base);
std::int64_t stamp(const PoseSample& sample, TimeBase base);

// A pose between two consecutive samples: linear in position, SLERP in
// rotation, at `alpha` (0 at `before`, 1 at `after`).
struct InterpolatedPose {
  PoseSample before, after;
  double alpha = 0;
  Pose T_origin_cam = Pose::Identity();
  Pose T_scanner = Pose::Identity();
  std::optional<Matrix6> covariance;  // between the two frames' (linear)
};

// Why a time has no pose: `out_of_history` (before the oldest or after the
// newest sample), `not_tracking` (a sample around it is not tracking, or a
// new segment starts between them), `reset` (a reset lies between them).
struct HistoryMiss {
  std::string code;
  std::string message;
};

// The mean of a run of samples and how far they spread around it: for a
// snapshot at rest. `usable` is false when the run is empty, or a sample is
// not tracking, or a reset or a new segment lies inside it.
struct MeanPose {
  bool usable = false;
  int frames = 0;
  Pose T_origin_cam = Pose::Identity();
  Pose T_scanner = Pose::Identity();
  double spread_mm = 0, spread_deg = 0;  // of the scanner pose: largest distance and angle from the mean
  Pose T_correction = Pose::Identity();  // the one all the samples were taken under
  int segment = 0;                       // the samples'
};
MeanPose mean_pose(const std::vector<PoseSample>& samples);

class PoseHistory {
 public:
  explicit PoseHistory(double span_s = 600) : span_ns_(static_cast<std::int64_t>(span_s * 1e9)) {}

  // Appends the newest sample and forgets those older than the span (by the
  // monotonic clock).
  void add(const PoseSample& sample);
  // The newest sample as measured again (its frame's keyframe work done);
  // added when it is not of the same frame and epoch.
  void replace_newest(const PoseSample& sample);
  std::variant<InterpolatedPose, HistoryMiss> at(TimeBase base, std::int64_t t_ns) const;
  const std::deque<PoseSample>& samples() const { return samples_; }

 private:
  std::int64_t span_ns_;
  std::deque<PoseSample> samples_;
};

}  // namespace vodom
