// Point files for the alignment: PLY clouds (ASCII or binary little-endian,
// vertex x y z as float or double) and plain "x y z" text lists.
#pragma once

#include <Eigen/Core>
#include <stdexcept>
#include <string>
#include <vector>

namespace vodom {

class PointFileError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

std::vector<Eigen::Vector3d> load_ply_points(const std::string& path);
void save_ply_points(const std::string& path, const std::vector<Eigen::Vector3d>& points);  // ASCII
// A cloud as binary little-endian PLY, vertex x y z (and intensity, when
// given: one per point) as float; written to a temporary file and renamed,
// so that a failed write leaves no half cloud behind.
void save_ply_cloud(const std::string& path, const std::vector<Eigen::Vector3f>& points,
                    const std::vector<float>& intensity = {});
// One point per line, "x y z" (commas allowed); '#' starts a comment.
std::vector<Eigen::Vector3d> load_point_list(const std::string& path);

}  // namespace vodom
