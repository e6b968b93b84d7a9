// Trajectory files: TUM and KITTI text (docs/formats.md).
#pragma once

#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

#include "core/types.h"

namespace vodom {


enum class TrajectoryFormat { tum, kitti };

// "tum" or "kitti", else throws std::invalid_argument.
TrajectoryFormat parse_trajectory_format(const std::string& name);

class TrajectoryError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// One line of a trajectory file, without the newline.
std::string format_pose_line(const StampedPose& pose, TrajectoryFormat format);
// Seconds with nine decimals from integer nanoseconds, exactly.
std::string format_seconds(std::int64_t t_ns);
// Parses a decimal seconds string into nanoseconds without losing digits.
bool parse_seconds(const std::string& text, std::int64_t& t_ns);

Trajectory load_trajectory(const std::string& path, TrajectoryFormat format);
void save_trajectory(const std::string& path, const Trajectory& trajectory, TrajectoryFormat format);

}  // namespace vodom
