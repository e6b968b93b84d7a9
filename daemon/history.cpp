// Pose history and interpolation.
#include "daemon/history.h"

#include <iomanip>
#include <sstream>

#include "core/metrics.h"

namespace vodom {
namespace {

std::string seconds_text(std::int64_t t_ns) {
  std::ostringstream s;
  s << std::fixed << std::setprecision(6) << seconds(t_ns);
  return s.str();
}

}  // namespace

const char* to_string(TimeBase base) {
  switch (base) {
    case TimeBase::source:
      return "t_source";
    case TimeBase::monotonic:
      return "t_monotonic";
    case TimeBase::wall:
      return "t_wall";
  }
  return "unknown";
}

std::int64_t stamp(const PoseSample& sample, TimeBase base) {
  switch (base) {
    case TimeBase::source:
      return sample.t_source_ns;
    case TimeBase::monotonic:
      return sample.t_monotonic_ns;
    case TimeBase::wall:
      return sample.t_wall_ns;
  }
  return 0;
}

namespace {

// The chordal mean of rotations near each other: the normalised sum of their
// quaternions, each on the hemisphere of the first.
Eigen::Matrix3d mean_rotation(const std::vector<Eigen::Matrix3d>& rotations) {
  Eigen::Vector4d sum = Eigen::Vector4d::Zero();
  const Eigen::Quaterniond first(rotations.front());
  for (const Eigen::Matrix3d& R : rotations) {
    Eigen::Quaterniond q(R);
    if (q.dot(first) < 0) q.coeffs() = -q.coeffs();
    sum += q.coeffs();
  }
  return Eigen::Quaterniond(sum.normalized()).toRotationMatrix();
}

Pose mean_of(const std::vector<Pose>& poses) {
  Eigen::Vector3d t = Eigen::Vector3d::Zero();
  std::vector<Eigen::Matrix3d> rotations;
  for (const Pose& T : poses) {
    t += T.translation();
    rotations.push_back(T.linear());
  }
  Pose mean = Pose::Identity();
  mean.linear() = mean_rotation(rotations);
  mean.translation() = t / static_cast<double>(poses.size());
  return mean;
}

}  // namespace

MeanPose mean_pose(const std::vector<PoseSample>& samples) {
  MeanPose m;
  if (samples.empty()) return m;
  std::vector<Pose> cam, scanner;
  for (std::size_t i = 0; i < samples.size(); ++i) {
    const PoseSample& s = samples[i];
    if (s.tracking != TrackingState::tracking || s.epoch != samples.front().epoch) return m;
    if (i > 0 && (s.segment_start || s.segment != samples.front().segment)) return m;
    // A correction (`correct`) in the window moved the poses: not one still stretch.
    if (s.T_correction.matrix() != samples.front().T_correction.matrix()) return m;
    cam.push_back(s.T_origin_cam);
    scanner.push_back(s.T_scanner);
  }
  m.usable = true;
  m.frames = static_cast<int>(samples.size());
  m.T_correction = samples.front().T_correction;
  m.segment = samples.front().segment;
  m.T_origin_cam = mean_of(cam);
  m.T_scanner = mean_of(scanner);
  for (const Pose& T : scanner) {
    m.spread_mm = std::max(m.spread_mm, 1e3 * (T.translation() - m.T_scanner.translation()).norm());
    m.spread_deg = std::max(m.spread_deg, rotation_angle_deg(m.T_scanner.linear().transpose() * T.linear()));
  }
  return m;
}

void PoseHistory::add(const PoseSample& sample) {
  samples_.push_back(sample);
  while (!samples_.empty() && sample.t_monotonic_ns - samples_.front().t_monotonic_ns > span_ns_)
    samples_.pop_front();
}

void PoseHistory::replace_newest(const PoseSample& sample) {
  if (!samples_.empty() && samples_.back().frame == sample.frame && samples_.back().epoch == sample.epoch) {
    samples_.back() = sample;
    return;
  }
  add(sample);
}

std::variant<InterpolatedPose, HistoryMiss> PoseHistory::at(TimeBase base, std::int64_t t_ns) const {
  const std::string name = to_string(base);
  if (samples_.empty()) return HistoryMiss{"out_of_history", "no pose has been recorded yet"};
  auto not_tracking = [&](const PoseSample& s) {
    return HistoryMiss{"not_tracking", name + " " + seconds_text(t_ns) + " is in a lost interval: frame " +
                                           std::to_string(s.frame) + " is " + to_string(s.tracking)};
  };
  // Newest first: a replay that starts over repeats its source times, and
  // the latest pass is the one meant.
  for (std::size_t i = samples_.size(); i-- > 0;) {
    const PoseSample& b = samples_[i];
    if (stamp(b, base) == t_ns) {
      if (b.tracking != TrackingState::tracking) return not_tracking(b);
      return InterpolatedPose{b, b, 0.0, b.T_origin_cam, b.T_scanner, b.covariance};
    }
    if (i == 0) break;
    const PoseSample& a = samples_[i - 1];
    if (!(stamp(a, base) < t_ns && t_ns < stamp(b, base))) continue;
    if (a.epoch != b.epoch)
      return HistoryMiss{"reset", name + " " + seconds_text(t_ns) + " falls on a reset (between frames " +
                                      std::to_string(a.frame) + " and " + std::to_string(b.frame) + ")"};
    if (a.tracking != TrackingState::tracking) return not_tracking(a);
    if (b.tracking != TrackingState::tracking) return not_tracking(b);
    if (b.segment_start)
      return HistoryMiss{"not_tracking", name + " " + seconds_text(t_ns) + " falls in a gap: frame " +
                                             std::to_string(b.frame) + " starts a new segment"};
    const double alpha = static_cast<double>(t_ns - stamp(a, base)) / static_cast<double>(stamp(b, base) - stamp(a, base));
    std::optional<Matrix6> covariance;
    if (a.covariance && b.covariance) covariance = (1 - alpha) * *a.covariance + alpha * *b.covariance;
    return InterpolatedPose{a, b, alpha, interpolate(a.T_origin_cam, b.T_origin_cam, alpha),
                            interpolate(a.T_scanner, b.T_scanner, alpha), covariance};
  }
  return HistoryMiss{"out_of_history", name + " " + seconds_text(t_ns) + " is outside the history (" +
                                           seconds_text(stamp(samples_.front(), base)) + " to " +
                                           seconds_text(stamp(samples_.back(), base)) + ")"};
}

}  // namespace vodom
