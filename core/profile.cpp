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

void follow_joins(const OdometryResult& result, std::vector<Pose>& poses, std::vector<int>& segments) {
  if (!result.joined_segment) return;
  for (std::size_t i = 0; i < poses.size() && i < segments.size(); ++i) {
    if (segments[i] != *result.joined_segment) continue;
    poses[i] = result.T_join * poses[i];
    segments[i] = result.segment;
  }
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
