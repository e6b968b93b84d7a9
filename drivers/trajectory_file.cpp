// TUM ("t tx ty tz qx qy qz qw") and KITTI (3x4 row-major [R|t]) trajectory files.
#include "drivers/trajectory_file.h"

#include <cmath>
#include <fstream>
#include <iomanip>
#include <sstream>

namespace vodom {

TrajectoryFormat parse_trajectory_format(const std::string& name) {
  if (name == "tum") return TrajectoryFormat::tum;
  if (name == "kitti") return TrajectoryFormat::kitti;
  throw std::invalid_argument("unknown trajectory format '" + name + "' (known: tum, kitti)");
}

std::string format_seconds(std::int64_t t_ns) {
  const bool negative = t_ns < 0;
  const std::uint64_t magnitude =
      negative ? static_cast<std::uint64_t>(-(t_ns + 1)) + 1 : static_cast<std::uint64_t>(t_ns);
  std::string fraction = std::to_string(magnitude % 1000000000ULL);
  fraction.insert(0, 9 - fraction.size(), '0');
  return (negative ? "-" : "") + std::to_string(magnitude / 1000000000ULL) + "." + fraction;
}

bool parse_seconds(const std::string& text, std::int64_t& t_ns) {
  if (text.empty()) return false;
  if (text.find_first_of("eE") != std::string::npos) {
    char* end = nullptr;
    const double s = std::strtod(text.c_str(), &end);
    if (end == text.c_str() || *end != '\0' || !std::isfinite(s)) return false;
    t_ns = std::llround(s * 1e9);
    return true;
  }
  std::size_t pos = 0;
  const bool negative = text[0] == '-';
  if (negative || text[0] == '+') pos = 1;
  std::int64_t whole = 0, fraction = 0;
  int digits = 0;
  bool any = false, dot = false;
  for (; pos < text.size(); ++pos) {
    const char c = text[pos];
    if (c == '.' && !dot) {
      dot = true;
    } else if (c >= '0' && c <= '9') {
      any = true;
      if (!dot) {
        if (whole > 9'000'000'000LL) return false;
        whole = whole * 10 + (c - '0');
      } else if (digits < 9) {
        fraction = fraction * 10 + (c - '0');
        ++digits;
      }
    } else {
      return false;
    }
  }
  if (!any) return false;
  for (; digits < 9; ++digits) fraction *= 10;
  t_ns = whole * 1'000'000'000LL + fraction;
  if (negative) t_ns = -t_ns;
  return true;
}

std::string format_pose_line(const StampedPose& pose, TrajectoryFormat format) {
  std::ostringstream out;
  const Eigen::Matrix4d& m = pose.T.matrix();
  if (format == TrajectoryFormat::kitti) {
    out << std::scientific << std::setprecision(9);
    for (int i = 0; i < 12; ++i) out << (i ? " " : "") << m(i / 4, i % 4);
    return out.str();
  }
  const Eigen::Quaterniond q(pose.T.linear());
  const Eigen::Vector3d t = pose.T.translation();
  out << format_seconds(pose.t_ns) << std::fixed << std::setprecision(9) << ' ' << t.x() << ' ' << t.y()
      << ' ' << t.z() << std::setprecision(12) << ' ' << q.x() << ' ' << q.y() << ' ' << q.z() << ' '
      << q.w();
  return out.str();
}

Trajectory load_trajectory(const std::string& path, TrajectoryFormat format) {
  std::ifstream in(path);
  if (!in) throw TrajectoryError(path + ": cannot open the file");
  Trajectory trajectory;
  std::string line;
  int line_number = 0;
  while (std::getline(in, line)) {
    ++line_number;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    const std::size_t first = line.find_first_not_of(" \t");
    if (first == std::string::npos || line[first] == '#') continue;
    std::istringstream fields(line);
    const std::string where = path + ":" + std::to_string(line_number) + ": ";
    StampedPose pose;
    if (format == TrajectoryFormat::tum) {
      std::string stamp;
      double v[7];
      fields >> stamp;
      for (double& x : v) fields >> x;
      if (!fields || !parse_seconds(stamp, pose.t_ns)) {
        throw TrajectoryError(where + "expected 't tx ty tz qx qy qz qw'");
      }
      Eigen::Quaterniond q(v[6], v[3], v[4], v[5]);
      if (!(q.norm() > 0.5 && q.norm() < 1.5)) throw TrajectoryError(where + "quaternion is not unit");
      pose.T.linear() = q.normalized().toRotationMatrix();
      pose.T.translation() = Eigen::Vector3d(v[0], v[1], v[2]);
    } else {
      double v[12];
      for (double& x : v) fields >> x;
      if (!fields) throw TrajectoryError(where + "expected 12 numbers (3x4 row-major [R|t])");
      Eigen::Matrix4d m = Eigen::Matrix4d::Identity();
      for (int i = 0; i < 12; ++i) m(i / 4, i % 4) = v[i];
      pose.T.matrix() = m;
      pose.t_ns = static_cast<std::int64_t>(trajectory.size());
    }
    if (!pose.T.matrix().allFinite()) throw TrajectoryError(where + "value is not finite");
    trajectory.push_back(pose);
  }
  return trajectory;
}

void save_trajectory(const std::string& path, const Trajectory& trajectory, TrajectoryFormat format) {
  std::ofstream out(path, std::ios::trunc);
  if (!out) throw TrajectoryError(path + ": cannot open for writing");
  if (format == TrajectoryFormat::tum) out << "# timestamp tx ty tz qx qy qz qw\n";
  for (const StampedPose& pose : trajectory) out << format_pose_line(pose, format) << '\n';
  out.flush();
  if (!out) throw TrajectoryError(path + ": write failed");
}

}  // namespace vodom
