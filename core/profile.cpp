// Profile definitions.
#include "core/profile.h"

#include <stdexcept>

namespace vodom {

const std::vector<std::string>& profile_names() {
  static const std::vector<std::string> names = {"default", "seed"};
  return names;
}

Profile profile_named(const std::string& name) {
  if (name == "default") return {name, KeyframeParams{}};
  if (name == "seed") return {name, FrameToFrameParams{}};
  std::string known;
  for (const std::string& n : profile_names()) known += (known.empty() ? "" : ", ") + n;
  throw std::invalid_argument("unknown profile '" + name + "' (known: " + known + ")");
}

std::unique_ptr<Odometer> make_odometer(StereoCalibration calibration, const Profile& profile) {
  struct Make {
    StereoCalibration& calibration;
    std::unique_ptr<Odometer> operator()(const FrameToFrameParams& p) const {
      return std::make_unique<FrameToFrameOdometer>(std::move(calibration), p);
    }
    std::unique_ptr<Odometer> operator()(const KeyframeParams& p) const {
      return std::make_unique<KeyframeOdometer>(std::move(calibration), p);
    }
  };
  return std::visit(Make{calibration}, profile.params);
}

void MappedPoses::add(const OdometryResult& result) {
  frames_.push_back({result.keyframe_id, result.T_kf_cam, result.T_origin_cam, result.segment});
}

std::vector<Pose> MappedPoses::poses(const Odometer& odometer) const {
  const std::size_t n = frames_.size();
  std::vector<Pose> out(n, Pose::Identity());
  std::vector<char> anchored(n, 0);
  for (std::size_t i = 0; i < n; ++i) {
    const Frame& f = frames_[i];
    if (const auto kf = f.keyframe != 0 ? odometer.kept_keyframe(f.keyframe) : std::nullopt) {
      out[i] = kf->T_origin_kf * f.T_kf_cam;
      anchored[i] = 1;
    }
  }
  // The rest by the reported motion from a neighbour: the one before, unless
  // the nearest kept frame before (or the first frame, the origin) is of
  // another segment and the one after of its own.
  auto step = [&](std::size_t from, std::size_t to) {
    return Pose(out[from] * frames_[from].reported.inverse(Eigen::Isometry) * frames_[to].reported);
  };
  std::vector<std::ptrdiff_t> next(n + 1, -1);
  for (std::size_t i = n; i-- > 0;) next[i] = anchored[i] ? static_cast<std::ptrdiff_t>(i) : next[i + 1];
  std::ptrdiff_t previous = -1;
  for (std::size_t i = 0; i < n; ++i) {
    if (anchored[i]) {
      previous = static_cast<std::ptrdiff_t>(i);
      continue;
    }
    const int segment = frames_[i].segment;
    const std::ptrdiff_t after = next[i];
    const int before = frames_[previous >= 0 ? static_cast<std::size_t>(previous) : 0].segment;
    const bool from_after = i > 0 && after >= 0 && frames_[static_cast<std::size_t>(after)].segment == segment &&
                            before != segment;
    if (from_after) {
      // The run up to `after`, backwards from it.
      for (std::size_t j = static_cast<std::size_t>(after); j-- > i;) out[j] = step(j + 1, j);
      i = static_cast<std::size_t>(after) - 1;
    } else if (i > 0) {
      out[i] = step(i - 1, i);
    } else {
      out[i] = frames_[i].reported;
    }
  }
  return out;
}

const char* to_string(TrackingState state) {
  switch (state) {
    case TrackingState::initializing:
      return "initializing";
    case TrackingState::tracking:
      return "tracking";
    case TrackingState::lost:
      return "lost";
  }
  return "unknown";
}

}  // namespace vodom
