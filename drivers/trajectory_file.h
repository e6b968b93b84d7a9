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

// ScannerPose.txt (docs/formats.md): "Scan: N", then the scanner pose as 4
// rows of 4 numbers, lengths in millimetres or metres.
struct NumberedPose {
  long long scan = 0;
  Pose T = Pose::Identity();
};
// Whether the first line that is not blank or a comment starts with "Scan:".
bool is_scanner_pose_file(const std::string& path);
// Throws TrajectoryError naming the line: a broken block, a rotation that
// is not one (orthonormal within 1e-6), a number twice.
std::vector<NumberedPose> load_scanner_poses(const std::string& path, bool millimetres);
// The same from text (a `snapshots` reply's); `origin` names it in errors.
std::vector<NumberedPose> parse_scanner_poses(const std::string& text, const std::string& origin, bool millimetres);
std::string scanner_pose_text(const std::vector<NumberedPose>& poses, bool millimetres);

}  // namespace vodom
