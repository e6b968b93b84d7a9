// Fits used by calibration: planes (the thesis' precision check), spheres of
// known radius in a point cloud (scanner side of the alignment), sphere
// centres from a stereo pair (odometer side), and the correspondence search
// between two small sets of centres.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <vector>

#include "core/calibration.h"
#include "core/types.h"

namespace vodom {

struct PlaneFit {
  Eigen::Vector3d centroid = Eigen::Vector3d::Zero();
  Eigen::Vector3d normal = Eigen::Vector3d::UnitZ();  // eigenvector of the smallest scatter eigenvalue
  std::vector<double> distances;                      // signed point-to-plane, per point
  double mean_abs_m = 0, std_m = 0;
};
// Empty with fewer than 3 points or when they are collinear.
std::optional<PlaneFit> fit_plane(const std::vector<Eigen::Vector3d>& points);

struct SphereFit {
  Eigen::Vector3d centre = Eigen::Vector3d::Zero();
  int inliers = 0;
  double rms_m = 0;  // of |p - c| - r over the inliers
};
// Spheres of radius `radius_m` in a cloud: RANSAC on point triples, then a
// least-squares refinement, repeated on what remains until no sphere has
// `min_inliers` points within `tolerance_m` of its surface. Deterministic for a seed.
std::vector<SphereFit> find_spheres(const std::vector<Eigen::Vector3d>& cloud, double radius_m,
                                    double tolerance_m, int min_inliers, int max_spheres,
                                    std::uint32_t seed = 1);
// Refines one sphere of known radius from a rough seed (points within 2 r).
std::optional<SphereFit> fit_sphere_near(const std::vector<Eigen::Vector3d>& cloud,
                                         const Eigen::Vector3d& seed, double radius_m, double tolerance_m);

// Centres of bright round blobs in a rectified image, as the pixel where the
// ray through the sphere's centre meets the image: the silhouette of a sphere
// is a cone around that ray, whose trace is an ellipse with the ray on its
// major axis, not at its centre.
std::vector<cv::Point2d> sphere_image_centres(const cv::Mat& rectified, const cv::Matx34d& P,
                                              double min_area_px, double threshold = -1);

// Sphere centres in the left rectified camera from a rectified pair: blobs in
// both images matched along rows, triangulated with Q.
std::vector<Eigen::Vector3d> stereo_sphere_centres(const cv::Mat& left_rect, const cv::Mat& right_rect,
                                                   const StereoCalibration& calibration, double min_area_px,
                                                   double max_row_difference_px = 2.0);

struct Alignment {
  bool ok = false;
  std::string error;
  Pose T_to_from = Pose::Identity();  // maps `from` points onto `to`
  std::vector<int> match;             // match[i]: index in `to` of from[i]
  std::vector<double> residuals_m;    // per point after the fit
  double rms_m = 0, std_m = 0;
};
// Rigid alignment of two sets of centres whose order is unknown (small sets:
// every assignment is tried, at most 8 points) or known (`ordered`).
Alignment align_point_sets(const std::vector<Eigen::Vector3d>& from, const std::vector<Eigen::Vector3d>& to,
                           bool ordered = false);

}  // namespace vodom
