// Profiles: a name for a method and its values. `default` is the keyframe
// method, `seed` the thesis' frame-to-frame method with the thesis' values
// (docs/product.md). `vodom run --profile`, `vodom bench --profile` and
// vodomd's `profile` key select one.
#pragma once

#include <memory>
#include <string>
#include <variant>
#include <vector>

#include "core/frame_to_frame.h"
#include "core/keyframe_odometer.h"

namespace vodom {

struct Profile {
  std::string name;
  std::variant<FrameToFrameParams, KeyframeParams> params;
};

// The known profile names, the default first.
const std::vector<std::string>& profile_names();
// The named profile, or throws std::invalid_argument naming the known ones.
Profile profile_named(const std::string& name);

std::unique_ptr<Odometer> make_odometer(StereoCalibration calibration, const Profile& profile);

}  // namespace vodom
