// Ray-cast stereo renderer with band-limited procedural texture.
//
// Texture is filtered by the pixel footprint (a box filter over tiles, fading
// towards the mean as a pattern falls below the pixel size), so that distant
// surfaces do not alias into flickering false corners that no real lens
// would produce.
#include "drivers/synthetic.h"

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <opencv2/calib3d.hpp>
#include <opencv2/core/eigen.hpp>
#include <opencv2/imgcodecs.hpp>
#include <random>
#include <stdexcept>

#include "core/metrics.h"
#include "drivers/point_files.h"
#include "drivers/recorded.h"
#include "drivers/trajectory_file.h"

namespace vodom::synth {
namespace {

constexpr double kPi = 3.14159265358979323846;

inline std::uint32_t hash3(std::int32_t x, std::int32_t y, std::uint32_t s) {
  std::uint32_t h = s * 0x9E3779B9u ^ static_cast<std::uint32_t>(x) * 0x85EBCA6Bu ^
                    static_cast<std::uint32_t>(y) * 0xC2B2AE35u;
  h ^= h >> 16;
  h *= 0x7FEB352Du;
  h ^= h >> 15;
  h *= 0x846CA68Bu;
  h ^= h >> 16;
  return h;
}

inline double unit(std::uint32_t h) { return static_cast<double>(h >> 8) * (1.0 / 16777216.0); }

// Share of a box filter of width w (in cells) centred at fraction f of a cell
// that falls on the previous, this and the next cell.
inline void box_weights(double f, double w, double out[3]) {
  const double half = 0.5 * w;
  out[0] = std::max(0.0, half - f) / w;
  out[2] = std::max(0.0, f + half - 1.0) / w;
  out[1] = 1.0 - out[0] - out[2];
}

// Random-valued tiles of side `size`, each row shifted by a random offset
// (bricks) so that edges meet in irregular T-junctions, box-filtered by the
// footprint.
double tiles(double u, double v, double size, std::uint32_t seed, double footprint) {
  const double w = std::max(footprint / size, 1e-4);
  if (w >= 1.0) return 0.5;
  const double y = v / size;
  const double iy = std::floor(y);
  double wy[3];
  box_weights(y - iy, w, wy);
  double sum = 0.0;
  for (int dy = -1; dy <= 1; ++dy) {
    if (wy[dy + 1] <= 0.0) continue;
    const auto row = static_cast<std::int32_t>(iy) + dy;
    const double x = u / size + unit(hash3(row, 0x5bd1, seed));
    const double ix = std::floor(x);
    double wx[3];
    box_weights(x - ix, w, wx);
    for (int dx = -1; dx <= 1; ++dx) {
      if (wx[dx + 1] <= 0.0) continue;
      sum += wy[dy + 1] * wx[dx + 1] * unit(hash3(static_cast<std::int32_t>(ix) + dx, row, seed));
    }
  }
  return sum + (0.5 - sum) * w;
}

// Smooth value noise of feature size `size`, faded by the footprint.
double value_noise(double u, double v, double size, std::uint32_t seed, double footprint) {
  const double w = footprint / size;
  if (w >= 1.0) return 0.5;
  const double x = u / size, y = v / size;
  const double ix = std::floor(x), iy = std::floor(y);
  double fx = x - ix, fy = y - iy;
  fx = fx * fx * (3 - 2 * fx);
  fy = fy * fy * (3 - 2 * fy);
  const auto X = static_cast<std::int32_t>(ix), Y = static_cast<std::int32_t>(iy);
  const double a = unit(hash3(X, Y, seed)), b = unit(hash3(X + 1, Y, seed));
  const double c = unit(hash3(X, Y + 1, seed)), d = unit(hash3(X + 1, Y + 1, seed));
  const double value = (a * (1 - fx) + b * fx) * (1 - fy) + (c * (1 - fx) + d * fx) * fy;
  return value + (0.5 - value) * w;
}

// Value noise of unit standard deviation (about: the smoothed uniform
// values of value_noise have a deviation of 0.21), zero mean.
double unit_noise(double u, double v, double size, std::uint32_t seed, double footprint) {
  return (value_noise(u, v, size, seed, footprint) - 0.5) / 0.21;
}

// The weak-texture surfaces: albedo = base + contrast * (a zero-mean pattern
// of unit deviation up close).
double weak_texture(const Material& m, double u, double v, double footprint) {
  const double t = m.tile_m;
  double pattern = 0.0;
  switch (m.surface) {
    case Surface::plaster:
    case Surface::polished:
      // Blotches, a finer mottle, the marks of the trowel and the grain of the sand.
      pattern = 0.55 * unit_noise(u, v, t, m.seed, footprint) + 0.45 * unit_noise(u, v, 0.2 * t, m.seed + 1, footprint) +
                0.5 * unit_noise(u, v, 0.015, m.seed + 2, footprint) +
                0.5 * unit_noise(u, v, 0.004, m.seed + 3, footprint);
      break;
    case Surface::whitewash:
      // Long strokes of the brush along u, over a fine grain.
      pattern = 0.7 * unit_noise(0.15 * u, v, 0.1 * t, m.seed, footprint) +
                0.5 * unit_noise(u, v, 0.012, m.seed + 1, footprint) +
                0.5 * unit_noise(u, v, 0.003, m.seed + 2, footprint);
      break;
    case Surface::stone: {
      // Courses of blocks (each its own tone), joints a little darker, rough grain.
      const double row = std::floor(v / t);
      const double shifted = u / (1.6 * t) + 0.5 * unit(hash3(static_cast<std::int32_t>(row), 3, m.seed));
      const double column = std::floor(shifted);
      const double tone = unit(hash3(static_cast<std::int32_t>(column), static_cast<std::int32_t>(row), m.seed)) - 0.5;
      const double fu = shifted - column, fv = v / t - row;
      const double joint_width = 0.012 / t;  // 12 mm joints
      const double joint = (fu < joint_width || fv < joint_width) ? 1.0 : 0.0;
      // The joints fade like any detail smaller than a pixel.
      const double fade = std::clamp(1.0 - footprint / 0.012, 0.0, 1.0);
      pattern = 1.2 * tone - 1.5 * joint * fade + 0.6 * unit_noise(u, v, 0.01, m.seed + 1, footprint);
      break;
    }
    case Surface::patterned:
      break;
  }
  return std::clamp(m.base + m.contrast * pattern, 0.02, 1.0);
}

double albedo(const Material& m, double u, double v, double footprint) {
  if (m.surface != Surface::patterned) return weak_texture(m, u, v, footprint);
  if (m.contrast <= 0.0f) {
    // Bare: a faint, very smooth shading variation and nothing to track.
    return m.base + 0.04 * (value_noise(u, v, 1.5, m.seed, footprint) - 0.5);
  }
  const double t = m.tile_m;
  const double coarse = tiles(u, v, 4.0 * t, m.seed, footprint);
  const double fine = tiles(u + 17.3, v + 5.1, t, m.seed + 1, footprint);
  const double grain = value_noise(u, v, 0.5 * t, m.seed + 2, footprint);
  const double a = m.base + m.contrast * (0.55 * (coarse - 0.5) + 0.4 * (fine - 0.5) + 0.3 * (grain - 0.5));
  return std::clamp(a, 0.02, 1.0);
}

struct Hit {
  double t = std::numeric_limits<double>::infinity();
  int axis = 0;
  bool positive_face = false;  // hit the +axis face
  int material = 0;
  Eigen::Vector3d normal_towards_viewer;
  Eigen::Vector3d texture_origin = Eigen::Vector3d::Zero();  // the box's
};

// Nearest hit of the ray o + t d (|d| = 1) with the scene: its room and the
// solids listed (indices into scene.solids, in their order), or every solid
// when there is no list.
bool intersect(const Scene& scene, const Eigen::Vector3d& o, const Eigen::Vector3d& d, Hit& hit,
               const std::vector<int>* solids = nullptr) {
  // Room interior: the ray leaves through the nearest far plane.
  {
    double t_best = std::numeric_limits<double>::infinity();
    int axis_best = -1;
    bool positive = false;
    for (int a = 0; a < 3; ++a) {
      if (std::abs(d[a]) < 1e-12) continue;
      const bool pos = d[a] > 0;
      const double t = ((pos ? scene.room.max[a] : scene.room.min[a]) - o[a]) / d[a];
      if (t > 0 && t < t_best) {
        t_best = t;
        axis_best = a;
        positive = pos;
      }
    }
    if (axis_best < 0) return false;
    hit.t = t_best;
    hit.axis = axis_best;
    hit.positive_face = positive;
    hit.material = scene.room.material[2 * axis_best + (positive ? 1 : 0)];
    hit.texture_origin = scene.room.texture_origin;
    hit.normal_towards_viewer = Eigen::Vector3d::Zero();
    hit.normal_towards_viewer[axis_best] = positive ? -1.0 : 1.0;
  }
  const std::size_t count = solids ? solids->size() : scene.solids.size();
  for (std::size_t k = 0; k < count; ++k) {
    const Box& box = scene.solids[solids ? static_cast<std::size_t>((*solids)[k]) : k];
    double t_near = -std::numeric_limits<double>::infinity();
    double t_far = std::numeric_limits<double>::infinity();
    int axis_near = 0;
    bool inside_slabs = true;
    for (int a = 0; a < 3 && inside_slabs; ++a) {
      if (std::abs(d[a]) < 1e-12) {
        if (o[a] < box.min[a] || o[a] > box.max[a]) inside_slabs = false;
        continue;
      }
      double t1 = (box.min[a] - o[a]) / d[a];
      double t2 = (box.max[a] - o[a]) / d[a];
      if (t1 > t2) std::swap(t1, t2);
      if (t1 > t_near) {
        t_near = t1;
        axis_near = a;
      }
      t_far = std::min(t_far, t2);
    }
    if (!inside_slabs || t_near > t_far || t_near <= 1e-9 || t_near >= hit.t) continue;
    const bool positive = d[axis_near] < 0;  // coming from the + side
    hit.t = t_near;
    hit.axis = axis_near;
    hit.positive_face = positive;
    hit.material = box.material[2 * axis_near + (positive ? 1 : 0)];
    hit.texture_origin = box.texture_origin;
    hit.normal_towards_viewer = Eigen::Vector3d::Zero();
    hit.normal_towards_viewer[axis_near] = positive ? 1.0 : -1.0;
  }
  return true;
}

// Surface coordinates of a point on a face whose normal is along `axis`.
inline void face_uv(const Eigen::Vector3d& p, int axis, double& u, double& v) {
  switch (axis) {
    case 0:
      u = p.z();
      v = p.y();
      break;
    case 1:
      u = p.x();
      v = p.z();
      break;
    default:
      u = p.x();
      v = p.y();
      break;
  }
}

// Runs `shade(ray)` for the unit ray of every pixel of a ray table, in
// parallel, and returns the image of its values (float, grey levels).
template <typename Shade>
cv::Mat shade_rays(const cv::Mat& rays, const Shade& shade) {
  cv::Mat image(rays.size(), CV_32F);
  cv::parallel_for_(cv::Range(0, rays.rows), [&](const cv::Range& range) {
    for (int y = range.start; y < range.end; ++y) {
      const auto* ray = rays.ptr<cv::Vec3f>(y);
      auto* out = image.ptr<float>(y);
      for (int x = 0; x < rays.cols; ++x) {
        out[x] = static_cast<float>(shade(Eigen::Vector3d(ray[x][0], ray[x][1], ray[x][2])));
      }
    }
  });
  return image;
}

// The ray table cut into squares of 16 pixels, each with the cone that
// holds its rays.
std::vector<RayTile> ray_tiles(const cv::Mat& rays) {
  constexpr int kTile = 16;
  std::vector<RayTile> tiles;
  for (int y0 = 0; y0 < rays.rows; y0 += kTile) {
    for (int x0 = 0; x0 < rays.cols; x0 += kTile) {
      RayTile tile;
      tile.pixels = cv::Rect(x0, y0, std::min(kTile, rays.cols - x0), std::min(kTile, rays.rows - y0));
      Eigen::Vector3d sum = Eigen::Vector3d::Zero();
      for (int y = tile.pixels.y; y < tile.pixels.br().y; ++y)
        for (int x = tile.pixels.x; x < tile.pixels.br().x; ++x) {
          const cv::Vec3f& r = rays.at<cv::Vec3f>(y, x);
          sum += Eigen::Vector3d(r[0], r[1], r[2]).normalized();
        }
      tile.axis = sum.normalized();
      // The widest ray is the one of the smallest cosine.
      double cosine = 1.0;
      for (int y = tile.pixels.y; y < tile.pixels.br().y; ++y)
        for (int x = tile.pixels.x; x < tile.pixels.br().x; ++x) {
          const cv::Vec3f& r = rays.at<cv::Vec3f>(y, x);
          cosine = std::min(cosine, Eigen::Vector3d(r[0], r[1], r[2]).normalized().dot(tile.axis));
        }
      // A ray table that is not finite everywhere: the tile tries every solid.
      tile.half_angle =
          std::isfinite(cosine) && tile.axis.allFinite() ? std::acos(std::clamp(cosine, -1.0, 1.0)) : kPi;
      tiles.push_back(tile);
    }
  }
  return tiles;
}

// The solids (indices in scene order) that a ray from `o` within `angle` of
// `axis` (unit) can meet: those whose bounding sphere reaches into the cone.
// Generous by a micro-radian and a micrometre, far beyond the rounding of the
// slab test, so that no solid a ray of the tile hits is ever left out.
void solids_in_cone(const Scene& scene, const Eigen::Vector3d& o, const Eigen::Vector3d& axis, double angle,
                    std::vector<int>& out) {
  out.clear();
  for (std::size_t k = 0; k < scene.solids.size(); ++k) {
    const Box& box = scene.solids[k];
    const Eigen::Vector3d to_centre = 0.5 * (box.min + box.max) - o;
    const double radius = 0.5 * (box.max - box.min).norm() + 1e-6;
    const double distance = to_centre.norm();
    bool seen = distance <= radius || angle >= kPi;
    if (!seen) {
      const double off_axis = std::acos(std::clamp(to_centre.dot(axis) / distance, -1.0, 1.0));
      seen = off_axis <= angle + std::asin(radius / distance) + 1e-6;
    }
    if (seen) out.push_back(static_cast<int>(k));
  }
}

cv::Mat ray_table(const cv::Matx33d& K, const cv::Mat& dist, cv::Size size) {
  std::vector<cv::Point2f> pixels;
  pixels.reserve(static_cast<std::size_t>(size.area()));
  for (int y = 0; y < size.height; ++y)
    for (int x = 0; x < size.width; ++x) pixels.emplace_back(static_cast<float>(x), static_cast<float>(y));
  std::vector<cv::Point2f> normalised;
  cv::undistortPoints(pixels, normalised, cv::Mat(K), dist, cv::noArray(), cv::noArray(),
                      cv::TermCriteria(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, 60, 1e-12));
  cv::Mat rays(size, CV_32FC3);
  for (int y = 0; y < size.height; ++y) {
    auto* row = rays.ptr<cv::Vec3f>(y);
    for (int x = 0; x < size.width; ++x) {
      const cv::Point2f& n = normalised[static_cast<std::size_t>(y) * size.width + x];
      const cv::Vec3f r(n.x, n.y, 1.0f);
      row[x] = r / static_cast<float>(cv::norm(r));
    }
  }
  return rays;
}

Pose make_pose(const Eigen::Vector3d& position, double yaw, double pitch = 0.0, double roll = 0.0) {
  Pose T = Pose::Identity();
  T.linear() =
      (Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitY()) * Eigen::AngleAxisd(pitch, Eigen::Vector3d::UnitX()) *
       Eigen::AngleAxisd(roll, Eigen::Vector3d::UnitZ()))
          .toRotationMatrix();
  T.translation() = position;
  return T;
}

double smoothstep(double x) {
  x = std::clamp(x, 0.0, 1.0);
  return x * x * (3 - 2 * x);
}

// A walk on the floor made of straight pieces and circular arcs, evaluated by
// distance. Heading yaw: direction (sin yaw, 0, cos yaw) in the x-z plane.
class Path {
 public:
  Path(Eigen::Vector3d start, double yaw) : start_(std::move(start)), yaw0_(yaw) {}
  Path& straight(double length) {
    pieces_.push_back({length, 0.0});
    return *this;
  }
  // Turns by `angle` (positive: yaw increases) on a circle of radius r.
  Path& arc(double radius, double angle) {
    pieces_.push_back({radius * std::abs(angle), angle / (radius * std::abs(angle))});
    return *this;
  }
  double length() const {
    double l = 0;
    for (const auto& p : pieces_) l += p.length;
    return l;
  }
  void at(double s, Eigen::Vector3d& position, double& yaw) const {
    position = start_;
    yaw = yaw0_;
    for (const auto& piece : pieces_) {
      const double ds = std::clamp(s, 0.0, piece.length);
      if (piece.curvature == 0.0) {
        position += ds * Eigen::Vector3d(std::sin(yaw), 0, std::cos(yaw));
      } else {
        const double k = piece.curvature;
        position.x() += (-std::cos(yaw + k * ds) + std::cos(yaw)) / k;
        position.z() += (std::sin(yaw + k * ds) - std::sin(yaw)) / k;
        yaw += k * ds;
      }
      s -= piece.length;
      if (s <= 0) break;
    }
  }

 private:
  struct Piece {
    double length;
    double curvature;
  };
  Eigen::Vector3d start_;
  double yaw0_;
  std::vector<Piece> pieces_;
};

// Head motion of a person carrying the rig: a step-rate bob, a slow sway,
// scaled by `amplitude` (0: the rig carried without a wobble, as it is when
// it comes to rest).
Pose walking(const Eigen::Vector3d& position, double yaw, double distance, double amplitude = 1.0) {
  const double bob = amplitude * 0.012 * std::sin(2 * kPi * distance / 0.7);
  const double sway = amplitude * 0.01 * std::sin(2 * kPi * distance / 1.4);
  const Eigen::Vector3d side(std::cos(yaw), 0, -std::sin(yaw));
  return make_pose(position + side * sway + Eigen::Vector3d(0, bob, 0),
                   yaw + amplitude * 0.015 * std::sin(2 * kPi * distance / 2.3),
                   -0.03 + amplitude * 0.01 * std::sin(2 * kPi * distance / 1.7),
                   amplitude * 0.008 * std::sin(2 * kPi * distance / 1.4));
}

// Around a furnished room from (0, 0, -1.8), heading +x, `laps` times: a
// rectangle of `along_x` by `along_z` metres of straight walls with corners
// rounded at 1 m, starting and ending in the middle of its first side.
std::shared_ptr<Path> rounded_rectangle(double along_x, double along_z, int laps) {
  auto path = std::make_shared<Path>(Eigen::Vector3d(0.0, 0.0, -1.8), kPi / 2);
  for (int lap = 0; lap < laps; ++lap) {
    path->straight(along_x / 2)
        .arc(1.0, -kPi / 2)
        .straight(along_z)
        .arc(1.0, -kPi / 2)
        .straight(along_x)
        .arc(1.0, -kPi / 2)
        .straight(along_z)
        .arc(1.0, -kPi / 2)
        .straight(along_x / 2);
  }
  return path;
}

// The path walked at an even pace over the scenario, wobbling as a person does.
std::function<Pose(double)> walked_along(std::shared_ptr<Path> path) {
  return [path](double s) {
    const double d = s * path->length();
    Eigen::Vector3d p;
    double yaw = 0;
    path->at(d, p, yaw);
    return walking(p, yaw, d);
  };
}

// 0 at both ends of a move, 1 in its middle, with zero slope at the ends: the
// wobble of walking grows out of a standing pose and fades into the next.
double bump(double a) {
  const double b = 4.0 * a * (1.0 - a);
  return b * b;
}

Box box(Eigen::Vector3d lo, Eigen::Vector3d hi, int material) {
  Box b{std::move(lo), std::move(hi), {}};
  b.material.fill(material);
  return b;
}

Material textured(std::uint32_t seed, float base, float contrast, float tile) {
  return Material{seed, base, contrast, tile};
}
Material bare(float base) { return Material{7, base, 0.0f, 1.0f}; }

// A long hall of paintings: pillars along the walls, paintings between them,
// display cases on the floor, a bare ceiling.
Scene make_hall() {
  Scene s;
  s.materials = {
      textured(11, 0.55f, 0.8f, 0.09f), textured(12, 0.5f, 0.8f, 0.1f),   bare(0.75f),
      textured(13, 0.45f, 0.7f, 0.15f), textured(14, 0.5f, 0.85f, 0.09f), textured(15, 0.6f, 0.7f, 0.06f),
      textured(16, 0.45f, 0.9f, 0.05f), textured(17, 0.5f, 0.9f, 0.06f)};
  s.room = Box{{-2.5, -2.2, -4.0}, {2.5, 1.4, 26.0}, {0, 1, 2, 3, 4, 4}};
  for (double z = -2.0; z <= 26.0; z += 4.0) {
    s.solids.push_back(box({-2.5, -2.2, z - 0.2}, {-2.1, 1.4, z + 0.2}, 5));
    s.solids.push_back(box({2.1, -2.2, z - 0.2}, {2.5, 1.4, z + 0.2}, 5));
    s.solids.push_back(box({-2.5, -1.3, z + 1.3}, {-2.44, -0.3, z + 2.7}, 6));
    s.solids.push_back(box({2.44, -1.2, z + 1.2}, {2.5, -0.2, z + 2.8}, 7));
  }
  for (double z = 1.0; z <= 24.0; z += 6.0) {
    s.solids.push_back(box({1.3, 0.4, z - 0.4}, {1.9, 1.4, z + 0.4}, 6));
    s.solids.push_back(box({-1.9, 0.5, z + 2.6}, {-1.3, 1.4, z + 3.4}, 7));
  }
  return s;
}

// A colonnade of copies: pillars every 2 m along both walls, all alike, and
// between them on the +x wall prints of one painting, all alike; only the
// walls and the floor behind and below them differ from place to place.
Scene make_colonnade() {
  Scene s;
  s.materials = {textured(41, 0.55f, 0.8f, 0.09f), textured(42, 0.5f, 0.8f, 0.1f), bare(0.75f),
                 textured(43, 0.45f, 0.7f, 0.15f), textured(44, 0.5f, 0.85f, 0.09f), textured(45, 0.6f, 0.7f, 0.06f),
                 textured(46, 0.45f, 0.9f, 0.05f)};
  s.room = Box{{-2.5, -2.2, -4.0}, {2.5, 1.4, 14.0}, {0, 1, 2, 3, 4, 4}};
  auto copy = [&](Eigen::Vector3d lo, Eigen::Vector3d hi, int material) {
    Box b = box(lo, hi, material);
    b.texture_origin = lo;
    s.solids.push_back(b);
  };
  for (double z = -4.0; z <= 14.0; z += 2.0) {
    copy({-2.5, -2.2, z - 0.2}, {-2.1, 1.4, z + 0.2}, 5);
    copy({2.1, -2.2, z - 0.2}, {2.5, 1.4, z + 0.2}, 5);
    copy({2.44, -1.0, z + 0.5}, {2.5, -0.2, z + 1.5}, 6);
  }
  return s;
}

// A furnished room; with `bare_wall`, the +x wall carries no texture at all.
Scene make_room(bool bare_wall) {
  Scene s;
  s.materials = {textured(31, 0.55f, 0.8f, 0.08f),
                 textured(32, 0.5f, 0.8f, 0.1f),
                 bare(0.75f),
                 textured(33, 0.45f, 0.7f, 0.14f),
                 textured(34, 0.5f, 0.85f, 0.09f),
                 textured(35, 0.55f, 0.8f, 0.07f),
                 textured(36, 0.4f, 0.9f, 0.05f),
                 bare(0.62f)};
  s.room = Box{{-4.0, -1.8, -3.5}, {4.0, 1.3, 4.5}, {0, bare_wall ? 7 : 1, 2, 3, 4, 0}};
  s.solids.push_back(box({-4.0, -0.7, -1.0}, {-3.4, 1.3, 1.0}, 5));      // cabinet on the -x wall
  s.solids.push_back(box({-0.8, 0.55, 0.0}, {0.8, 1.3, 1.0}, 6));        // table
  s.solids.push_back(box({2.8, -1.8, 3.0}, {3.3, 1.3, 3.5}, 5));         // column
  s.solids.push_back(box({-2.0, 0.5, 3.9}, {-0.5, 1.3, 4.5}, 6));        // chest on the +z wall
  s.solids.push_back(box({1.0, -0.5, -3.5}, {2.5, 1.3, -3.0}, 5));       // cabinet on the -z wall
  s.solids.push_back(box({-3.99, -1.2, -2.8}, {-3.94, -0.2, -1.4}, 6));  // painting
  return s;
}

Material weak(Surface surface, std::uint32_t seed, float base, float contrast, float size, float gloss = 0.0f) {
  return Material{seed, base, contrast, size, surface, gloss};
}

// A plastered hall: plaster walls of a few grey levels, a whitewashed vault,
// a polished floor that mirrors the light, stone pillars, and one painting
// in a corner of the end wall.
Scene make_plaster_hall() {
  Scene s;
  s.materials = {weak(Surface::plaster, 51, 0.70f, 0.050f, 0.35f),
                 weak(Surface::plaster, 52, 0.72f, 0.045f, 0.40f),
                 weak(Surface::whitewash, 53, 0.85f, 0.045f, 0.50f),
                 weak(Surface::polished, 54, 0.45f, 0.040f, 0.30f, 0.5f),
                 weak(Surface::plaster, 55, 0.74f, 0.050f, 0.30f),
                 weak(Surface::plaster, 56, 0.70f, 0.050f, 0.35f),
                 textured(57, 0.5f, 0.85f, 0.05f),
                 weak(Surface::stone, 58, 0.55f, 0.060f, 0.30f)};
  s.room = Box{{-2.5, -2.2, -2.0}, {2.5, 1.4, 10.0}, {0, 1, 2, 3, 5, 4}};
  s.solids.push_back(box({1.3, -1.2, 9.96}, {2.3, -0.3, 10.0}, 6));  // the painting
  for (double z : {2.0, 6.0}) {
    s.solids.push_back(box({-2.5, -2.2, z - 0.25}, {-2.15, 1.4, z + 0.25}, 7));
    s.solids.push_back(box({2.15, -2.2, z - 0.25}, {2.5, 1.4, z + 0.25}, 7));
  }
  return s;
}

}  // namespace

const std::vector<std::string>& scenario_names() {
  static const std::vector<std::string> names = {"line",        "turntable", "promenade", "static", "stations",
                                                 "textureless", "plaster",   "blackout",  "revisit",  "twins",  "loop3",
                                                 "chessboard"};
  return names;
}

Scenario make_scenario(const std::string& name) {
  Scenario sc;
  sc.name = name;
  sc.fps = 20.0;
  if (name == "line") {
    sc.description = "straight walk of 20 m down a long hall";
    sc.scene = make_hall();
    sc.default_frames = 400;
    sc.T_world_left = [](double s) {
      const double d = 20.0 * s;
      return walking(Eigen::Vector3d(0.0, 0.0, d), 0.0, d);
    };
  } else if (name == "turntable") {
    sc.description = "full 360 degree turn on a 0.3 m arm in a furnished room";
    sc.scene = make_room(false);
    sc.default_frames = 360;
    sc.T_world_left = [](double s) {
      const double yaw = 2 * kPi * s;
      const Eigen::Vector3d centre(0.0, 0.0, -1.5);
      return make_pose(centre + 0.3 * Eigen::Vector3d(std::sin(yaw), 0, std::cos(yaw)), yaw, -0.02);
    };
  } else if (name == "promenade") {
    sc.description = "closed walk around a furnished room, back to the start";
    sc.scene = make_room(false);
    sc.default_frames = 480;
    sc.T_world_left = walked_along(rounded_rectangle(2.4, 2.6, 1));
  } else if (name == "loop3") {
    sc.description = "three laps of a furnished room, 60 m, each back where the first began";
    sc.scene = make_room(false);
    // 20 fps, 600 frames a lap of 19.9 m (1.0 m/s): a rectangle of 3.2 m by
    // 3.6 m with rounded corners, 1.4 m from the walls.
    sc.default_frames = 1801;
    sc.T_world_left = walked_along(rounded_rectangle(3.2, 3.6, 3));
  } else if (name == "static") {
    sc.description = "the rig standing still for 30 s";
    sc.scene = make_room(false);
    sc.default_frames = 600;
    sc.T_world_left = [](double) { return make_pose({0.3, 0.0, -1.0}, 0.2, -0.03); };
  } else if (name == "stations") {
    sc.description = "walk through a hall of paintings, standing still at five scan stations";
    sc.scene = make_hall();
    sc.default_frames = 390;
    sc.T_world_left = [](double s) {
      // Five stations (30 units standing) joined by four moves (60 units each).
      static const double x[] = {0.0, 0.4, -0.3, 0.5, 0.0};
      static const double yaw[] = {0.0, 0.3, -0.25, 0.35, 0.0};
      const double unit = s * 390.0;
      const int k = std::min(4, static_cast<int>(unit / 90.0));
      const double local = unit - 90.0 * k;
      if (local <= 30.0 || k == 4) {
        return make_pose({x[k], 0.0, 4.5 * k}, yaw[k], -0.03);
      }
      const double a = smoothstep((local - 30.0) / 60.0);
      const double z = 4.5 * (k + a);
      // The wobble fades in and out with the move, so that the walk ends
      // exactly at the next station's pose.
      return walking(Eigen::Vector3d(x[k] + a * (x[k + 1] - x[k]), 0.0, z),
                     yaw[k] + a * (yaw[k + 1] - yaw[k]), z, bump(a));
    };
  } else if (name == "textureless") {
    sc.description = "turn to a bare wall until it fills the view, wait, turn back";
    sc.scene = make_room(true);
    sc.default_frames = 300;
    sc.T_world_left = [](double s) {
      const Eigen::Vector3d start(0.5, 0.0, 0.5), wall(3.0, 0.0, 0.6);
      double a = 0;
      if (s < 0.3) {
        a = smoothstep(s / 0.3);
      } else if (s < 0.6) {
        a = 1.0;
      } else {
        a = 1.0 - smoothstep((s - 0.6) / 0.4);
      }
      return make_pose(start + a * (wall - start), a * kPi / 2, -0.02);
    };
  } else if (name == "plaster") {
    sc.description =
        "along a plastered hall and up to its plain end wall, to 0.6 m, then standing still (sensor noise 2)";
    sc.scene = make_plaster_hall();
    sc.default_frames = 300;
    sc.noise_sigma = 2.0;
    sc.T_world_left = [](double s) {
      // 230 frames of walking (10.6 m at about 0.9 m/s, slowing down at the
      // end), then 70 standing; the view turns from the left wall to the
      // end wall, which at 0.6 m fills it with plaster alone.
      const double walk = std::min(1.0, s * 300.0 / 230.0);
      const double a = smoothstep(walk);
      const double z = -1.2 + 10.6 * a;  // the end wall is at z = 10
      const double x = -1.3 + 0.8 * a;
      const double yaw = -0.45 * (1.0 - smoothstep(std::min(1.0, walk / 0.8)));
      const double distance = 10.6 * a;
      return walking(Eigen::Vector3d(x, 0.0, z), yaw, distance, 1.0 - smoothstep((walk - 0.7) / 0.3));
    };
  } else if (name == "blackout") {
    sc.description =
        "three stations in a hall of paintings; the lenses covered for 2 s at the second and for 1 s walking on";
    sc.scene = make_hall();
    sc.default_frames = 400;
    // 20 fps: station A for 40 frames, 80 frames to B (2.5 m), B for 120
    // frames (covered 160-199), 100 frames to C (4 m; covered 280-299, while
    // the rig walks 1.2 m at its fastest), C for 60 frames.
    sc.covered = {{160.0 / 399, 200.0 / 399}, {280.0 / 399, 300.0 / 399}};
    sc.T_world_left = [](double s) {
      struct Station {
        double x, z, yaw;
      };
      static const Station st[] = {{0.0, 0.0, 0.0}, {0.3, 2.5, 0.25}, {-0.2, 6.5, -0.2}};
      const double f = s * 399.0;
      auto move = [&](int k, double a) {
        const double e = smoothstep(a);
        const double z = st[k].z + e * (st[k + 1].z - st[k].z);
        return walking(Eigen::Vector3d(st[k].x + e * (st[k + 1].x - st[k].x), 0.0, z),
                       st[k].yaw + e * (st[k + 1].yaw - st[k].yaw), z, bump(e));
      };
      auto at = [&](int k) { return make_pose({st[k].x, 0.0, st[k].z}, st[k].yaw, -0.03); };
      if (f <= 40) return at(0);
      if (f < 120) return move(0, (f - 40) / 80.0);
      if (f <= 240) return at(1);
      if (f < 340) return move(1, (f - 240) / 100.0);
      return at(2);
    };
  } else if (name == "twins") {
    sc.description =
        "three stations before prints of one painting between alike pillars; the lenses covered for 1 s walking "
        "to the third";
    sc.scene = make_colonnade();
    sc.default_frames = 260;
    // 20 fps, facing the +x wall from 1.9 m: A before the print at z = 1
    // (40 frames), 60 frames to B before its twin at z = 3, B (40), 60
    // frames to C at z = 5 (covered 160-179, the middle of the move, about
    // 0.9 m walked blind), C (60).
    sc.covered = {{160.0 / 259, 180.0 / 259}};
    sc.T_world_left = [](double s) {
      const double f = s * 259.0;
      auto at = [](double z) { return make_pose({0.6, 0.0, z}, kPi / 2, -0.03); };
      auto move = [&](double z0, double a) {
        const double e = smoothstep(a);
        const double z = z0 + 2.0 * e;
        return walking(Eigen::Vector3d(0.6, 0.0, z), kPi / 2, z, bump(e));
      };
      if (f <= 40) return at(1.0);
      if (f < 100) return move(1.0, (f - 40) / 60.0);
      if (f <= 140) return at(3.0);
      if (f < 200) return move(3.0, (f - 140) / 60.0);
      return at(5.0);
    };
  } else if (name == "revisit") {
    sc.description =
        "three stations down a hall of paintings, then back to the first, scanned again from a step beside it";
    sc.scene = make_hall();
    sc.default_frames = 460;
    // 20 fps: A (30 frames), 3 m to B, B (30), 3 m to C, C (30), a half
    // turn, 6.6 m back facing the way, a half turn, a step, A' (45).
    struct Waypoint {
      double frame, x, z, yaw;
    };
    static const Waypoint w[] = {{0, 0.0, 0.0, 0.0},         {30, 0.0, 0.0, 0.0},       {90, 0.4, 3.0, 0.3},
                                 {120, 0.4, 3.0, 0.3},       {180, -0.3, 6.0, -0.25},   {210, -0.3, 6.0, -0.25},
                                 {250, -0.3, 6.0, kPi - 0.25}, {350, 0.2, -0.6, kPi + 0.1}, {390, 0.2, -0.6, 0.1},
                                 {415, 0.15, -0.25, 0.06},   {459, 0.15, -0.25, 0.06}};
    sc.T_world_left = [](double s) {
      const double f = s * 459.0;
      std::size_t k = 0;
      while (k + 2 < std::size(w) && f > w[k + 1].frame) ++k;
      const Waypoint& a = w[k];
      const Waypoint& b = w[k + 1];
      const double e = smoothstep((f - a.frame) / (b.frame - a.frame));
      const Eigen::Vector3d p(a.x + e * (b.x - a.x), 0.0, a.z + e * (b.z - a.z));
      const double yaw = a.yaw + e * (b.yaw - a.yaw);
      const double length = std::hypot(b.x - a.x, b.z - a.z);
      // Walking wobbles; turning on the spot and standing do not.
      if (length < 0.5) return make_pose(p, yaw, -0.03);
      return walking(p, yaw, e * length, bump(e));
    };
  } else if (name == "chessboard") {
    sc.description = "a 9x6 chessboard of 40 mm squares held still in twelve poses in front of the rig";
    sc.scene = make_room(false);
    sc.default_frames = 300;
    sc.T_world_left = [](double) { return Pose::Identity(); };
    sc.T_left_board = [inner = sc.board_inner, square = sc.board_square_m](double s) {
      // Board centres across the view at 0.7 to 1.3 m, tilted up to ~30 deg.
      static const double poses[12][6] = {
          {0.0, 0.0, 0.9, 0.0, 0.0, 0.0},        {-0.25, -0.15, 0.8, 0.3, 0.2, 0.1},
          {0.25, -0.15, 0.85, -0.3, 0.25, -0.1}, {-0.25, 0.15, 0.9, 0.25, -0.3, 0.05},
          {0.25, 0.15, 0.8, -0.2, -0.25, 0.15},  {0.0, -0.2, 1.1, 0.0, 0.45, 0.0},
          {0.0, 0.2, 1.1, 0.0, -0.45, 0.2},      {-0.35, 0.0, 1.2, 0.5, 0.0, -0.1},
          {0.35, 0.0, 1.2, -0.5, 0.0, 0.1},      {0.0, 0.0, 1.3, 0.2, 0.2, 0.3},
          {-0.15, 0.1, 0.7, -0.15, 0.3, -0.2},   {0.15, -0.1, 0.75, 0.35, -0.2, 0.25}};
      auto pose_of = [&](int k) {
        const double* p = poses[k];
        Pose T = Pose::Identity();
        T.linear() = (Eigen::AngleAxisd(p[3], Eigen::Vector3d::UnitY()) *
                      Eigen::AngleAxisd(p[4], Eigen::Vector3d::UnitX()) *
                      Eigen::AngleAxisd(p[5], Eigen::Vector3d::UnitZ()))
                         .toRotationMatrix();
        const Eigen::Vector3d half(0.5 * (inner.width - 1) * square, 0.5 * (inner.height - 1) * square, 0.0);
        T.translation() = Eigen::Vector3d(p[0], p[1], p[2]) - T.linear() * half;
        return T;
      };
      // Each pose: 15 units held still, then 10 units moving to the next.
      const double unit = std::clamp(s, 0.0, 1.0) * 12 * 25 - 1e-9;
      const int k = std::clamp(static_cast<int>(unit / 25), 0, 11);
      const double local = unit - 25.0 * k;
      if (local < 15.0 || k == 11) return pose_of(k);
      const double a = smoothstep((local - 15.0) / 10.0);
      return interpolate(pose_of(k), pose_of(k + 1), a);
    };
  } else {
    std::string known;
    for (const auto& n : scenario_names()) known += (known.empty() ? "" : ", ") + n;
    throw std::invalid_argument("unknown scenario '" + name + "' (known: " + known + ")");
  }
  return sc;
}

Renderer::Renderer(Scene scene, RigOptions rig, std::uint64_t seed)
    : scene_(std::move(scene)), rig_(rig), seed_(seed) {
  const double sx = rig_.size.width / 1280.0;
  const double sy = rig_.size.height / 1024.0;
  const double f = 0.5 * rig_.size.width / std::tan(0.5 * rig_.hfov_deg * kPi / 180.0);
  const cv::Matx33d K_left(f, 0, 0.5 * (rig_.size.width - 1) + 3.0 * sx, 0, f,
                           0.5 * (rig_.size.height - 1) - 2.0 * sy, 0, 0, 1);
  const cv::Matx33d K_right(f * 1.003, 0, 0.5 * (rig_.size.width - 1) - 4.0 * sx, 0, f * 1.002,
                            0.5 * (rig_.size.height - 1) + 1.5 * sy, 0, 0, 1);
  cv::Mat D_left = cv::Mat::zeros(1, 5, CV_64F), D_right = cv::Mat::zeros(1, 5, CV_64F);
  if (rig_.distortion) {
    D_left = (cv::Mat_<double>(1, 5) << -0.12, 0.05, 0.0004, -0.0003, 0.0);
    D_right = (cv::Mat_<double>(1, 5) << -0.115, 0.048, -0.0002, 0.0003, 0.0);
  }
  // Right camera: baseline along x and a slight mounting rotation.
  cv::Matx33d R;
  cv::Rodrigues(cv::Vec3d(0.002, -0.004, 0.001), R);
  const cv::Vec3d centre_right(rig_.baseline_m, 0, 0);
  const cv::Vec3d T = -(R * centre_right);
  calibration_ = calibration_from_raw(K_left, D_left, K_right, D_right, R, T, rig_.size);

  // The right camera in the left one's frame, turned by the misalignment in its own axes.
  cv::Matx33d turned;
  cv::Rodrigues(rig_.misalign_deg * (kPi / 180.0), turned);
  Eigen::Matrix3d R_left_right;
  cv::cv2eigen(cv::Matx33d(R.t() * turned), R_left_right);
  T_left_right_ = Pose::Identity();
  T_left_right_.linear() = R_left_right;
  T_left_right_.translation() = Eigen::Vector3d(rig_.baseline_m, 0, 0);

  rays_left_ = ray_table(K_left, D_left, rig_.size);
  rays_right_ = ray_table(K_right, D_right, rig_.size);
  tiles_left_ = ray_tiles(rays_left_);
  tiles_right_ = ray_tiles(rays_right_);
  pixel_angle_left_ = 1.0 / K_left(0, 0);
  pixel_angle_right_ = 1.0 / K_right(0, 0);
}

Pose Renderer::T_left_rect() const {
  Pose T = Pose::Identity();
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) T.linear()(r, c) = calibration_.R_left(c, r);  // RL^T
  return T;
}

cv::Mat Renderer::render_camera(const Pose& T_world_cam, bool right_camera, double gain,
                                std::uint64_t noise_seed, double noise_sigma) const {
  return expose(shade_camera(T_world_cam, right_camera, gain), noise_seed, noise_sigma);
}

cv::Mat Renderer::shade_camera(const Pose& T_world_cam, bool right_camera, double gain, const Scene* scene) const {
  // A rig standing still sees its own scene again (`static`, every station):
  // the light of each pixel is kept from the camera's last view, and only
  // the gain is new.
  cv::Mat light;
  if (!scene) {
    std::lock_guard lock(last_view_->mutex);
    const auto& last = last_view_->camera[right_camera ? 1 : 0];
    if (last && last->first.matrix() == T_world_cam.matrix()) light = last->second;
  }
  if (light.empty()) {
    light = shade_light(T_world_cam, right_camera, scene ? *scene : scene_);
    if (!scene) {
      std::lock_guard lock(last_view_->mutex);
      last_view_->camera[right_camera ? 1 : 0] = std::make_pair(T_world_cam, light);
    }
  }
  cv::Mat image;
  light.convertTo(image, CV_32F, 255.0 * gain);
  return image;
}

cv::Mat Renderer::shade_light(const Pose& T_world_cam, bool right_camera, const Scene& seen) const {
  const cv::Mat& rays = right_camera ? rays_right_ : rays_left_;
  const double pixel_angle = right_camera ? pixel_angle_right_ : pixel_angle_left_;
  const std::vector<RayTile>& tiles = right_camera ? tiles_right_ : tiles_left_;
  const Eigen::Matrix3d R = T_world_cam.linear();
  const Eigen::Vector3d o = T_world_cam.translation();
  const auto shade = [&](const Eigen::Vector3d& ray_cam, const std::vector<int>& solids) {
    const Eigen::Vector3d d = R * ray_cam;
    Hit hit;
    if (!intersect(seen, o, d, hit, &solids)) return 0.0;
    const Eigen::Vector3d p = o + hit.t * d;
    double u = 0, v = 0;
    face_uv(p - hit.texture_origin, hit.axis, u, v);
    const double cos_incidence = std::max(0.25, std::abs(d.dot(hit.normal_towards_viewer)));
    const double footprint = hit.t * pixel_angle / cos_incidence;
    const Material& m = seen.materials[static_cast<std::size_t>(hit.material)];
    const double shade = 0.45 + 0.55 * std::max(0.0, hit.normal_towards_viewer.dot(seen.light_dir));
    double value = 0.06 + 0.88 * albedo(m, u, v, footprint) * shade;
    if (m.gloss > 0.0f) {
      // The light mirrored by the surface: where the reflected ray meets it.
      const Eigen::Vector3d& n = hit.normal_towards_viewer;
      const Eigen::Vector3d reflected = d - 2.0 * d.dot(n) * n;
      const double c = reflected.dot(seen.light_dir);
      value += m.gloss * std::pow(std::max(0.0, c), 400.0);
    }
    return value;
  };
  // Tile by tile, each ray tried only against the solids in its tile's cone
  // (the image is the same as with every solid tried: the nearest hit is
  // among them, and they keep their order).
  cv::Mat light(rays.size(), CV_64F);
  cv::parallel_for_(cv::Range(0, static_cast<int>(tiles.size())), [&](const cv::Range& range) {
    std::vector<int> solids;
    for (int i = range.start; i < range.end; ++i) {
      const RayTile& tile = tiles[static_cast<std::size_t>(i)];
      solids_in_cone(seen, o, R * tile.axis, tile.half_angle, solids);
      for (int y = tile.pixels.y; y < tile.pixels.br().y; ++y) {
        const auto* ray = rays.ptr<cv::Vec3f>(y);
        auto* out = light.ptr<double>(y);
        for (int x = tile.pixels.x; x < tile.pixels.br().x; ++x) {
          out[x] = shade(Eigen::Vector3d(ray[x][0], ray[x][1], ray[x][2]), solids);
        }
      }
    }
  });
  return light;
}

cv::Mat Renderer::expose(cv::Mat image, std::uint64_t noise_seed, double noise_sigma) const {
  if (noise_sigma > 0) {
    // Shot-noise-like: the deviation grows with the square root of the signal.
    cv::Mat noise(image.size(), CV_32F);
    cv::RNG rng(noise_seed);
    rng.fill(noise, cv::RNG::NORMAL, 0.0, 1.0);
    cv::Mat scale;
    cv::sqrt(cv::max(image, 1.0f) / 128.0f, scale);
    image += noise.mul(scale) * noise_sigma;
  }
  cv::Mat out;
  image.convertTo(out, CV_8U);  // rounds and saturates
  return out;
}

void Renderer::render(const Pose& T_world_left, std::int64_t frame, cv::Mat& left, cv::Mat& right) const {
  const double phase = static_cast<double>(seed_ % 1000);
  const double gain =
      1.0 + rig_.exposure_variation * std::sin(2 * kPi * static_cast<double>(frame) / 97.0 + phase);
  const std::uint64_t base = seed_ * 0x9E3779B97F4A7C15ULL + static_cast<std::uint64_t>(frame) * 2;
  left = render_camera(T_world_left, false, gain, base, rig_.noise_sigma);
  right = render_camera(T_world_left * T_left_right_, true, gain * 1.01, base + 1, rig_.noise_sigma);
}

double Renderer::depth_at(const Pose& T_world_left, cv::Point2d raw_pixel) const {
  std::vector<cv::Point2d> in{raw_pixel}, out;
  cv::undistortPoints(in, out, cv::Mat(calibration_.K_left), calibration_.dist_left, cv::noArray(),
                      cv::noArray(),
                      cv::TermCriteria(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, 60, 1e-14));
  const Eigen::Vector3d ray_cam = Eigen::Vector3d(out[0].x, out[0].y, 1.0).normalized();
  Hit hit;
  if (!intersect(scene_, T_world_left.translation(), T_world_left.linear() * ray_cam, hit)) {
    return std::numeric_limits<double>::quiet_NaN();
  }
  return hit.t * ray_cam.z();
}

Pose scanner_mount() {
  Pose T = Pose::Identity();
  // Scanner axes in the camera frame: x right, y the camera's z (forward),
  // z the camera's -y (up); then turned 4 degrees about the scanner's z.
  Eigen::Matrix3d axes;
  axes << 1, 0, 0, 0, 0, -1, 0, 1, 0;
  T.linear() = axes * Eigen::AngleAxisd(4.0 * kPi / 180.0, Eigen::Vector3d::UnitZ()).toRotationMatrix();
  T.translation() = Eigen::Vector3d(0.06, -0.35, -0.05);
  return T;
}

std::vector<ScanPoint> Renderer::scan(const Pose& T_world_scanner, const ScanOptions& options, std::uint64_t seed,
                                      const Scene* scene) const {
  if (!(options.step_deg > 0) || !(options.max_elevation_deg > options.min_elevation_deg) ||
      !(options.max_range_m > 0) || !(options.range_sigma_m >= 0))
    throw std::invalid_argument("scan: the step, the elevation span and the range must be positive");
  const Scene& seen = scene ? *scene : scene_;
  const double step = options.step_deg * kPi / 180.0;
  const int columns = static_cast<int>(std::lround(360.0 / options.step_deg));
  const int rows =
      static_cast<int>(std::floor((options.max_elevation_deg - options.min_elevation_deg) / options.step_deg + 1e-9)) + 1;
  std::vector<std::vector<ScanPoint>> by_row(static_cast<std::size_t>(rows));
  const Eigen::Matrix3d R = T_world_scanner.linear();
  const Eigen::Vector3d o = T_world_scanner.translation();
  cv::parallel_for_(cv::Range(0, rows), [&](const cv::Range& range) {
    for (int r = range.start; r < range.end; ++r) {
      const double elevation = options.min_elevation_deg * kPi / 180.0 + r * step;
      std::mt19937_64 rng(seed * 0x9E3779B97F4A7C15ULL + static_cast<std::uint64_t>(r));
      std::normal_distribution<double> noise(0.0, options.range_sigma_m);
      std::vector<ScanPoint>& out = by_row[static_cast<std::size_t>(r)];
      out.reserve(static_cast<std::size_t>(columns));
      for (int c = 0; c < columns; ++c) {
        const double azimuth = c * step;
        const Eigen::Vector3d ray(std::cos(elevation) * std::sin(azimuth), std::cos(elevation) * std::cos(azimuth),
                                  std::sin(elevation));
        const Eigen::Vector3d d = R * ray;
        Hit hit;
        const double dr = options.range_sigma_m > 0 ? noise(rng) : 0.0;
        if (!intersect(seen, o, d, hit) || hit.t > options.max_range_m) continue;
        const Eigen::Vector3d p = o + hit.t * d;
        double u = 0, v = 0;
        face_uv(p - hit.texture_origin, hit.axis, u, v);
        const double cos_incidence = std::max(0.05, std::abs(d.dot(hit.normal_towards_viewer)));
        const Material& m = seen.materials[static_cast<std::size_t>(hit.material)];
        const double intensity = albedo(m, u, v, hit.t * step / cos_incidence);
        out.push_back({((hit.t + dr) * ray).cast<float>(), static_cast<float>(intensity)});
      }
    }
  });
  std::vector<ScanPoint> points;
  for (const auto& row : by_row) points.insert(points.end(), row.begin(), row.end());
  return points;
}

namespace {

// Constant Gaussian read noise, then 8-bit quantisation.
cv::Mat with_sensor_noise(cv::Mat image, double noise_sigma, std::uint64_t noise_seed) {
  if (noise_sigma > 0) {
    cv::Mat noise(image.size(), CV_32F);
    cv::RNG rng(noise_seed);
    rng.fill(noise, cv::RNG::NORMAL, 0.0, noise_sigma);
    image += noise;
  }
  cv::Mat out;
  image.convertTo(out, CV_8U);
  return out;
}

// Integral of the unit square wave (+1 on even cells, -1 on odd ones).
double square_wave_integral(double u) {
  const double f = u - 2.0 * std::floor(u / 2.0);
  return f < 1.0 ? f : 2.0 - f;
}

// The square wave box-filtered over a width of w cells.
double filtered_square_wave(double u, double w) {
  w = std::max(w, 1e-4);
  return (square_wave_integral(u + 0.5 * w) - square_wave_integral(u - 0.5 * w)) / w;
}

cv::Mat render_board_view(const cv::Mat& rays, double pixel_angle, const Pose& T_cam_board, cv::Size inner,
                          double square, double noise_sigma, std::uint64_t noise_seed) {
  const Eigen::Vector3d normal = T_cam_board.linear().col(2);
  const Eigen::Vector3d origin = T_cam_board.translation();
  const Pose T_board_cam = T_cam_board.inverse();
  // The board's background: mid-grey with a faint smooth pattern.
  const cv::Mat image = shade_rays(rays, [&](const Eigen::Vector3d& d) {
    const double denom = normal.dot(d);
    double value = 0.35 + 0.03 * std::sin(7.0 * d.x()) * std::cos(6.0 * d.y());
    if (std::abs(denom) > 1e-9) {
      const double t = normal.dot(origin) / denom;
      if (t > 0) {
        const Eigen::Vector3d p = T_board_cam * (t * d);
        const double u = p.x() / square + 1.0, v = p.y() / square + 1.0;  // square indices
        const double w = t * pixel_angle / std::max(0.2, std::abs(denom)) / square;
        const bool on_squares = u >= 0 && v >= 0 && u <= inner.width + 1 && v <= inner.height + 1;
        const bool on_margin = u >= -1 && v >= -1 && u <= inner.width + 2 && v <= inner.height + 2;
        if (on_squares) {
          value = 0.5 - 0.4 * filtered_square_wave(u, w) * filtered_square_wave(v, w);
        } else if (on_margin) {
          value = 0.9;
        }
      }
    }
    return 255.0 * value;
  });
  return with_sensor_noise(image, noise_sigma, noise_seed);
}

}  // namespace

namespace {

cv::Mat render_sphere_view(const cv::Mat& rays, const std::vector<Eigen::Vector3d>& centres, double radius,
                           double noise_sigma, std::uint64_t noise_seed) {
  auto shade = [&](const Eigen::Vector3d& d) {
    double best = std::numeric_limits<double>::infinity(), value = 0.06;
    for (const Eigen::Vector3d& c : centres) {
      const double b = d.dot(c);
      const double disc = b * b - (c.squaredNorm() - radius * radius);
      if (disc < 0) continue;
      const double t = b - std::sqrt(disc);
      if (t <= 0 || t >= best) continue;
      best = t;
      const Eigen::Vector3d n = (t * d - c) / radius;
      // Lit from the camera, so the shading is symmetric about the view of the centre.
      value = 0.45 + 0.5 * std::max(0.0, -n.dot(d));
    }
    return value;
  };
  auto ray_at = [&](double x, double y) {
    // Rays vary smoothly: bilinear between the table's pixels.
    x = std::clamp(x, 0.0, rays.cols - 1.001);
    y = std::clamp(y, 0.0, rays.rows - 1.001);
    const int x0 = static_cast<int>(x), y0 = static_cast<int>(y);
    const double fx = x - x0, fy = y - y0;
    const cv::Vec3f r = rays.at<cv::Vec3f>(y0, x0) * static_cast<float>((1 - fx) * (1 - fy)) +
                        rays.at<cv::Vec3f>(y0, x0 + 1) * static_cast<float>(fx * (1 - fy)) +
                        rays.at<cv::Vec3f>(y0 + 1, x0) * static_cast<float>((1 - fx) * fy) +
                        rays.at<cv::Vec3f>(y0 + 1, x0 + 1) * static_cast<float>(fx * fy);
    return Eigen::Vector3d(r[0], r[1], r[2]).normalized();
  };
  cv::Mat image(rays.size(), CV_32F);
  cv::parallel_for_(cv::Range(0, rays.rows), [&](const cv::Range& range) {
    for (int y = range.start; y < range.end; ++y) {
      auto* out = image.ptr<float>(y);
      for (int x = 0; x < rays.cols; ++x) {
        // 4x4 samples over the pixel's area, as a sensor integrates light.
        double sum = 0;
        for (int sy = 0; sy < 4; ++sy)
          for (int sx = 0; sx < 4; ++sx) sum += shade(ray_at(x - 0.375 + 0.25 * sx, y - 0.375 + 0.25 * sy));
        out[x] = static_cast<float>(255.0 * sum / 16.0);
      }
    }
  });
  return with_sensor_noise(image, noise_sigma, noise_seed);
}

}  // namespace

void Renderer::render_spheres(const std::vector<Eigen::Vector3d>& centres_left, double radius_m,
                              std::uint64_t noise_seed, cv::Mat& left, cv::Mat& right) const {
  left = render_sphere_view(rays_left_, centres_left, radius_m, rig_.noise_sigma, noise_seed);
  std::vector<Eigen::Vector3d> centres_right;
  const Pose T_right_left = T_left_right_.inverse();
  for (const auto& c : centres_left) centres_right.push_back(T_right_left * c);
  right = render_sphere_view(rays_right_, centres_right, radius_m, rig_.noise_sigma, noise_seed + 1);
}

void Renderer::render_chessboard(const Pose& T_left_board, cv::Size inner, double square_m,
                                 std::uint64_t noise_seed, cv::Mat& left, cv::Mat& right) const {
  left = render_board_view(rays_left_, pixel_angle_left_, T_left_board, inner, square_m, rig_.noise_sigma,
                           noise_seed);
  right = render_board_view(rays_right_, pixel_angle_right_, T_left_right_.inverse() * T_left_board, inner,
                            square_m, rig_.noise_sigma, noise_seed + 1);
}

double Renderer::depth_rectified(const Pose& T_world_left, cv::Point2d pixel) const {
  const cv::Matx34d& P = calibration_.P_left;
  const Eigen::Vector3d ray_rect((pixel.x - P(0, 2)) / P(0, 0), (pixel.y - P(1, 2)) / P(1, 1), 1.0);
  const Eigen::Vector3d ray_left = T_left_rect().linear() * ray_rect.normalized();
  Hit hit;
  if (!intersect(scene_, T_world_left.translation(), T_world_left.linear() * ray_left, hit)) {
    return std::numeric_limits<double>::quiet_NaN();
  }
  return hit.t * ray_rect.normalized().z();
}

namespace {

RigOptions rig_for(const Scenario& scenario, RigOptions rig, bool noise_given) {
  if (scenario.noise_sigma && !noise_given) rig.noise_sigma = *scenario.noise_sigma;
  return rig;
}

int frames_for(const Scenario& scenario, const SynthOptions& options) {
  return options.frames > 0 ? options.frames : scenario.default_frames;
}

// The scenario with the conditions that change it: the fast turns on its
// path, the visitors' clothes among its materials.
Scenario scenario_for(const SynthOptions& options) {
  Scenario scenario = make_scenario(options.scenario);
  if (options.fps > 0) scenario.fps = options.fps;
  const Conditions& c = options.conditions;
  if (c.fast && !scenario.T_left_board) {
    // Pan of amplitude A and period P: the largest rate is 2 pi A / P = 120 deg/s.
    const double amplitude = 45.0 * kPi / 180.0, period_s = 2 * kPi * 45.0 / 120.0;
    const double span_s = (frames_for(scenario, options) - 1) / scenario.fps;
    scenario.T_world_left = [base = scenario.T_world_left, amplitude, period_s, span_s](double s) {
      const double yaw = amplitude * std::sin(2 * kPi * s * span_s / period_s);
      return Pose(base(s) * Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitY()));
    };
  }
  for (int i = 0; i < c.visitors; ++i) {
    Material clothes;
    clothes.seed = 7001 + static_cast<std::uint32_t>(i);
    clothes.base = 0.25f + 0.1f * static_cast<float>(i % 4);
    clothes.contrast = 0.7f;
    clothes.tile_m = 0.05f;
    scenario.scene.materials.push_back(clothes);
  }
  return scenario;
}

}  // namespace

std::string Conditions::describe() const {
  std::string out;
  auto add = [&](const std::string& part) { out += (out.empty() ? "" : ", ") + part; };
  if (visitors > 0) add(std::to_string(visitors) + " visitors");
  if (flicker_hz > 0) {
    char text[64];
    std::snprintf(text, sizeof text, "flicker %g Hz%s", flicker_hz, rolling_shutter ? " (rolling shutter)" : "");
    add(text);
  }
  if (exposure_steps) add("exposure steps");
  if (blur) add("motion blur");
  if (dim) add("dim");
  if (fast) add("fast turns");
  for (const auto& [from, to] : covered_s) {
    char text[64];
    std::snprintf(text, sizeof text, "covered %g-%g s", from, to);
    add(text);
  }
  if (flicker_hz > 0 || blur) {
    char text[32];
    std::snprintf(text, sizeof text, "exposure %g ms", exposure_ms);
    add(text);
  }
  return out;
}

SyntheticSource::SyntheticSource(const SynthOptions& options)
    : scenario_(scenario_for(options)),
      conditions_(options.conditions),
      renderer_(scenario_.scene, rig_for(scenario_, options.rig, options.noise_given), options.seed),
      frames_(frames_for(scenario_, options)),
      seed_(options.seed) {
  if (conditions_.visitors > 0) {
    // One after another over the sequence, each crossing the view where the
    // rig looks when it is halfway across.
    std::mt19937_64 rng(options.seed * 7919 + 17);
    std::uniform_real_distribution<double> distance(1.2, 3.5), speed(1.0, 1.5), side(0.0, 1.0);
    const double span_s = (frames_ - 1) / scenario_.fps, path_m = 5.0;
    const int first_material = static_cast<int>(scenario_.scene.materials.size()) - conditions_.visitors;
    for (int i = 0; i < conditions_.visitors; ++i) {
      const double centre_s = span_s * (i + 0.5) / conditions_.visitors;
      const double v = speed(rng), d = distance(rng);
      const double direction = side(rng) < 0.5 ? -1.0 : 1.0;
      const Pose T = T_world_left_at(centre_s);
      Eigen::Vector3d forward = T.linear().col(2), lateral = T.linear().col(0);
      forward.y() = 0;
      lateral.y() = 0;
      forward.normalize();
      lateral.normalize();
      Eigen::Vector3d centre = T.translation() + d * forward;
      centre.y() = scenario_.scene.room.max.y();  // on the floor (y points down)
      const double crossing_s = path_m / v;
      Visitor visitor;
      visitor.t0_s = centre_s - 0.5 * crossing_s;
      visitor.t1_s = centre_s + 0.5 * crossing_s;
      visitor.velocity = direction * v * lateral;
      visitor.start = centre - visitor.velocity * (0.5 * crossing_s);
      visitor.material = first_material + i;
      visitors_.push_back(visitor);
    }
  }
}

std::string SyntheticSource::describe() const {
  const std::string conditions = conditions_.describe();
  return "synthetic:" + scenario_.name + " (" + scenario_.description + ", " + std::to_string(frames_) + " frames" +
         (conditions.empty() ? "" : "; " + conditions) + ")";
}

std::int64_t SyntheticSource::t_ns(int frame) const {
  return std::llround(static_cast<double>(frame) * 1e9 / scenario_.fps);
}

Pose SyntheticSource::T_world_rect(double frame) const {
  const double s = frames_ > 1 ? frame / (frames_ - 1) : 0.0;
  return scenario_.T_world_left(s) * renderer_.T_left_rect();
}

Pose SyntheticSource::T_world_left_at(double t_s) const {
  const double s = frames_ > 1 ? std::clamp(t_s * scenario_.fps / (frames_ - 1), 0.0, 1.0) : 0.0;
  return scenario_.T_world_left(s);
}

Scene SyntheticSource::scene_at(double t_s) const {
  Scene scene = renderer_.scene();
  for (const Visitor& v : visitors_) {
    if (t_s < v.t0_s || t_s > v.t1_s) continue;
    const Eigen::Vector3d feet = v.start + v.velocity * (t_s - v.t0_s);
    Box person;
    person.min = feet - Eigen::Vector3d(0.25, 1.75, 0.25);
    person.max = feet + Eigen::Vector3d(0.25, 0.0, 0.25);
    person.material.fill(v.material);
    scene.solids.push_back(person);
  }
  return scene;
}

void SyntheticSource::render_conditions(int frame, cv::Mat& left, cv::Mat& right) const {
  const Conditions& c = conditions_;
  const double t = seconds_of(frame), exposure_s = 1e-3 * c.exposure_ms;
  // The same slow exposure drift and noise seeds as Renderer::render.
  const double phase = static_cast<double>(seed_ % 1000);
  const double drift = 1.0 + renderer_.rig().exposure_variation * std::sin(2 * kPi * frame / 97.0 + phase);
  const std::uint64_t base = seed_ * 0x9E3779B97F4A7C15ULL + static_cast<std::uint64_t>(frame) * 2;
  const double sigma = renderer_.rig().noise_sigma * (c.dim ? 3.0 : 1.0);
  for (int camera = 0; camera < 2; ++camera) {
    double gain = drift * (camera == 1 ? 1.01 : 1.0);
    if (c.exposure_steps) {
      // Steps of 25 frames, the right camera's 11 frames later and the other
      // way round: 0, +1, 0, -1 EV, and again.
      const int step = (frame + 11 * camera) / 25;
      const int ev = std::array<int, 4>{0, 1, 0, -1}[static_cast<std::size_t>((step + 2 * camera) % 4)];
      gain *= std::pow(2.0, ev);
    }
    const int samples = c.blur ? 7 : 1;
    cv::Mat image;
    for (int k = 0; k < samples; ++k) {
      const double tk = samples == 1 ? t : t - 0.5 * exposure_s + exposure_s * (k + 0.5) / samples;
      Pose T = T_world_left_at(tk);
      if (camera == 1) T = T * renderer_.T_left_right();
      const Scene scene = visitors_.empty() ? Scene{} : scene_at(tk);
      cv::Mat shaded = renderer_.shade_camera(T, camera == 1, gain / samples, visitors_.empty() ? nullptr : &scene);
      if (image.empty()) {
        image = shaded;
      } else {
        image += shaded;
      }
    }
    if (c.flicker_hz > 0) {
      // The light 1 - m cos(2 pi f tau), averaged over each row's exposure;
      // the cameras' clocks 0.5 % slow, the right one 1.3 ms behind.
      const double m = 0.3, w = 2 * kPi * c.flicker_hz;
      const double start = t * 1.005 + (camera == 1 ? 0.0013 : 0.0);
      const double readout_s = c.rolling_shutter ? 0.8 / scenario_.fps : 0.0;
      for (int r = 0; r < image.rows; ++r) {
        const double a = start + readout_s * r / image.rows;
        const double light =
            exposure_s > 0 ? 1 - m * (std::sin(w * (a + exposure_s)) - std::sin(w * a)) / (w * exposure_s)
                           : 1 - m * std::cos(w * a);
        image.row(r) *= light;
      }
    }
    (camera == 0 ? left : right) = renderer_.expose(image, base + static_cast<std::uint64_t>(camera), sigma);
  }
}

bool SyntheticSource::covered(int frame) const {
  const double s = frames_ > 1 ? static_cast<double>(frame) / (frames_ - 1) : 0.0;
  const double t = 1e-9 * static_cast<double>(t_ns(frame) - t_ns(0));
  return std::any_of(scenario_.covered.begin(), scenario_.covered.end(),
                     [s](const auto& c) { return s >= c.first && s < c.second; }) ||
         std::any_of(conditions_.covered_s.begin(), conditions_.covered_s.end(),
                     [t](const auto& c) { return t >= c.first && t < c.second; });
}

std::optional<StereoFrame> SyntheticSource::next() {
  if (next_ >= frames_) return std::nullopt;
  StereoFrame frame;
  frame.index = next_;
  frame.t_ns = t_ns(next_);
  frame.t_ns_right = frame.t_ns;
  const double s = frames_ > 1 ? static_cast<double>(next_) / (frames_ - 1) : 0.0;
  if (covered(next_)) {
    // A hand over the lenses: a little light through the fingers, evenly,
    // and the sensor's noise.
    const std::uint64_t base = seed_ * 0x9E3779B97F4A7C15ULL + static_cast<std::uint64_t>(next_) * 2;
    const double sigma = renderer_.rig().noise_sigma * (conditions_.dim ? 3.0 : 1.0);
    const cv::Mat dark(renderer_.rig().size, CV_32F, cv::Scalar(6.0));
    frame.left = renderer_.expose(dark.clone(), base, sigma);
    frame.right = renderer_.expose(dark.clone(), base + 1, sigma);
  } else if (scenario_.T_left_board) {
    renderer_.render_chessboard(scenario_.T_left_board(s), scenario_.board_inner, scenario_.board_square_m,
                                static_cast<std::uint64_t>(next_) * 2 + 1, frame.left, frame.right);
  } else if (conditions_.any()) {
    render_conditions(next_, frame.left, frame.right);
  } else {
    renderer_.render(scenario_.T_world_left(s), next_, frame.left, frame.right);
  }
  ++next_;
  return frame;
}

std::vector<int> SyntheticSource::station_frames(int min_frames) const {
  std::vector<int> stations;
  const auto same = [](const Pose& a, const Pose& b) {
    return (a.translation() - b.translation()).norm() < 1e-9 && (a.linear() - b.linear()).norm() < 1e-9;
  };
  int start = 0;
  for (int i = 1; i <= frames_; ++i) {
    if (i < frames_ && same(T_world_rect(i), T_world_rect(start))) continue;
    if (i - start >= min_frames) stations.push_back((start + i - 1) / 2);
    start = i;
  }
  return stations;
}

std::vector<ScanPoint> SyntheticSource::scan(int frame, const ScanOptions& options) const {
  const Scene scene = scene_at(seconds_of(frame));
  return renderer_.scan(T_world_rect(frame) * scanner_mount(), options,
                        seed_ * 7919 + static_cast<std::uint64_t>(frame), &scene);
}

std::optional<Trajectory> SyntheticSource::groundtruth() const {
  Trajectory gt;
  gt.reserve(static_cast<std::size_t>(frames_));
  for (int i = 0; i < frames_; ++i) gt.push_back({t_ns(i), T_world_rect(i)});
  return gt;
}

void write_sequence(SyntheticSource& source, const std::string& out_dir,
                    const std::function<void(int, int)>& progress, int max_frames) {
  SequenceWriter writer(out_dir);
  source.rewind();
  const int size = static_cast<int>(source.size());
  const int total = max_frames > 0 ? std::min(max_frames, size) : size;
  while (writer.frames() < total) {
    auto frame = source.next();
    if (!frame) break;
    writer.write(*frame);
    if (progress) progress(writer.frames(), total);
  }
  std::optional<Trajectory> groundtruth = source.groundtruth();
  if (groundtruth && groundtruth->size() > static_cast<std::size_t>(writer.frames())) {
    groundtruth->resize(static_cast<std::size_t>(writer.frames()));
  }
  writer.finish(source.calibration(), groundtruth);
  source.rewind();
}

void write_scans(const SyntheticSource& source, const std::string& out_dir, const std::vector<int>& frames,
                 const ScanOptions& options, const std::function<void(int, int)>& progress) {
  const std::filesystem::path dir = std::filesystem::path(out_dir) / "scans";
  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  if (ec) throw SourceError(dir.string() + ": cannot create the folder: " + ec.message());
  Trajectory truth;
  std::ofstream listed(dir / "frames.txt");
  if (!listed) throw SourceError((dir / "frames.txt").string() + ": cannot open for writing");
  listed << "# scan frame (the sequence's frame each scan was taken at)\n";
  int done = 0;
  for (const int frame : frames) {
    const std::vector<ScanPoint> points = source.scan(frame, options);
    std::vector<Eigen::Vector3f> positions;
    std::vector<float> intensities;
    positions.reserve(points.size());
    intensities.reserve(points.size());
    for (const ScanPoint& p : points) {
      positions.push_back(p.position);
      intensities.push_back(p.intensity);
    }
    char name[32];
    std::snprintf(name, sizeof name, "%03d.ply", done + 1);
    try {
      save_ply_cloud((dir / name).string(), positions, intensities);
    } catch (const PointFileError& e) {
      throw SourceError(e.what());
    }
    truth.push_back({source.t_ns(frame), source.T_world_rect(frame) * scanner_mount()});
    listed << done + 1 << ' ' << frame << '\n';
    ++done;
    if (progress) progress(done, static_cast<int>(frames.size()));
  }
  listed.close();
  if (!listed) throw SourceError((dir / "frames.txt").string() + ": write failed");
  save_trajectory((dir / "truth.txt").string(), truth, TrajectoryFormat::tum);
  StereoAlignment alignment;
  alignment.T_odometer_scanner = scanner_mount();
  alignment.T_scanner_odometer = scanner_mount().inverse();
  save_stereo_alignment((std::filesystem::path(out_dir) / "stereoAlign.yml").string(), alignment);
}

}  // namespace vodom::synth
