// TUM ("t tx ty tz qx qy qz qw") and KITTI (3x4 row-major [R|t]) trajectory files.
#include "drivers/trajectory_file.h"

#include <cmath>
#include <cstdio>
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

namespace {

// The lines of a text file without comments and blank lines, with their numbers.
std::vector<std::pair<int, std::string>> content_lines(std::istream& in) {
  std::vector<std::pair<int, std::string>> lines;
  std::string line;
  for (int n = 1; std::getline(in, line); ++n) {
    if (!line.empty() && line.back() == '\r') line.pop_back();
    const std::size_t first = line.find_first_not_of(" \t");
    if (first == std::string::npos || line[first] == '#') continue;
    lines.emplace_back(n, line.substr(first));
  }
  return lines;
}

std::vector<std::pair<int, std::string>> content_lines(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw TrajectoryError(path + ": cannot open the file");
  return content_lines(in);
}

std::vector<NumberedPose> scanner_poses(const std::vector<std::pair<int, std::string>>& lines, const std::string& path,
                                        bool millimetres);

}  // namespace

bool is_scanner_pose_file(const std::string& path) {
  const auto lines = content_lines(path);
  return !lines.empty() && lines.front().second.rfind("Scan:", 0) == 0;
}

std::vector<NumberedPose> load_scanner_poses(const std::string& path, bool millimetres) {
  return scanner_poses(content_lines(path), path, millimetres);
}

std::vector<NumberedPose> parse_scanner_poses(const std::string& text, const std::string& origin, bool millimetres) {
  std::istringstream in(text);
  return scanner_poses(content_lines(in), origin, millimetres);
}

namespace {

std::vector<NumberedPose> scanner_poses(const std::vector<std::pair<int, std::string>>& lines, const std::string& path,
                                        bool millimetres) {
  std::vector<NumberedPose> poses;
  for (std::size_t i = 0; i < lines.size();) {
    const std::string where = path + ":" + std::to_string(lines[i].first) + ": ";
    NumberedPose pose;
    std::istringstream head(lines[i].second.rfind("Scan:", 0) == 0 ? lines[i].second.substr(5) : std::string());
    std::string rest;
    if (!(head >> pose.scan) || (head >> rest)) throw TrajectoryError(where + "expected 'Scan: N'");
    for (const NumberedPose& p : poses)
      if (p.scan == pose.scan) throw TrajectoryError(where + "scan " + std::to_string(pose.scan) + " again");
    if (i + 4 >= lines.size())
      throw TrajectoryError(where + "the file ends before the 4 rows of scan " + std::to_string(pose.scan));
    Eigen::Matrix4d m;
    for (int r = 0; r < 4; ++r) {
      const auto& [number, text] = lines[i + 1 + static_cast<std::size_t>(r)];
      std::istringstream row(text);
      for (int c = 0; c < 4; ++c) row >> m(r, c);
      if (!row || (row >> rest) || !m.row(r).allFinite())
        throw TrajectoryError(path + ":" + std::to_string(number) + ": expected 4 numbers (row " +
                              std::to_string(r + 1) + " of scan " + std::to_string(pose.scan) + ")");
    }
    const Eigen::Matrix3d R = m.topLeftCorner<3, 3>();
    if ((R.transpose() * R - Eigen::Matrix3d::Identity()).norm() > 1e-6 || R.determinant() < 0 ||
        (m.row(3) - Eigen::RowVector4d(0, 0, 0, 1)).norm() > 1e-9)
      throw TrajectoryError(where + "scan " + std::to_string(pose.scan) + " is not a rigid pose");
    pose.T.linear() = R;
    pose.T.translation() = m.topRightCorner<3, 1>() * (millimetres ? 1e-3 : 1.0);
    poses.push_back(pose);
    i += 5;
  }
  return poses;
}

}  // namespace

std::string scanner_pose_text(const std::vector<NumberedPose>& poses, bool millimetres) {
  std::string out;
  char line[256];
  for (const NumberedPose& p : poses) {
    std::snprintf(line, sizeof line, "Scan: %lld\n", p.scan);
    out += line;
    const Eigen::Matrix4d& m = p.T.matrix();
    const double scale = millimetres ? 1000.0 : 1.0;
    for (int r = 0; r < 4; ++r) {
      std::snprintf(line, sizeof line, "%.15g %.15g %.15g %.15g\n", m(r, 0), m(r, 1), m(r, 2),
                    r < 3 ? m(r, 3) * scale : m(r, 3));
      out += line;
    }
  }
  return out;
}

}  // namespace vodom
