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
  frames_.push_back({result.keyframe_id, result.T_kf_cam, result.T_origin_cam});
}

std::vector<Pose> MappedPoses::poses(const Odometer& odometer) const {
  std::vector<Pose> out;
  out.reserve(frames_.size());
  for (std::size_t i = 0; i < frames_.size(); ++i) {
    const Frame& f = frames_[i];
    const auto kf = f.keyframe != 0 ? odometer.kept_keyframe(f.keyframe) : std::nullopt;
    if (kf) {
      out.push_back(kf->T_origin_kf * f.T_kf_cam);
    } else if (i > 0) {
      out.push_back(out.back() * frames_[i - 1].reported.inverse(Eigen::Isometry) * f.reported);
    } else {
      out.push_back(f.reported);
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
