// Plane, sphere and point-set fits for calibration, on Eigen and OpenCV.
#include "core/geometry_fit.h"

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <numeric>
#include <opencv2/imgproc.hpp>
#include <random>

#include "core/motion.h"

namespace vodom {

std::optional<PlaneFit> fit_plane(const std::vector<Eigen::Vector3d>& points) {
  if (points.size() < 3) return std::nullopt;
  PlaneFit fit;
  for (const auto& p : points) fit.centroid += p;
  fit.centroid /= static_cast<double>(points.size());
  Eigen::Matrix3d scatter = Eigen::Matrix3d::Zero();
  for (const auto& p : points) scatter += (p - fit.centroid) * (p - fit.centroid).transpose();
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> solver(scatter);
  if (solver.info() != Eigen::Success ||
      !(solver.eigenvalues()(1) > 1e-12 * std::max(1.0, solver.eigenvalues()(2)))) {
    return std::nullopt;
  }
  fit.normal = solver.eigenvectors().col(0);
  double sum = 0, sum2 = 0, sum_abs = 0;
  for (const auto& p : points) {
    const double d = fit.normal.dot(p - fit.centroid);
    fit.distances.push_back(d);
    sum += d;
    sum2 += d * d;
    sum_abs += std::abs(d);
  }
  const double n = static_cast<double>(points.size());
  fit.mean_abs_m = sum_abs / n;
  fit.std_m = std::sqrt(std::max(0.0, sum2 / n - (sum / n) * (sum / n)));
  return fit;
}

namespace {

// Gauss-Newton on the centre of a sphere of known radius.
Eigen::Vector3d refine_centre(const std::vector<Eigen::Vector3d>& pts, Eigen::Vector3d c, double r) {
  for (int it = 0; it < 20; ++it) {
    Eigen::Matrix3d H = Eigen::Matrix3d::Zero();
    Eigen::Vector3d g = Eigen::Vector3d::Zero();
    for (const auto& p : pts) {
      const Eigen::Vector3d d = c - p;
      const double n = d.norm();
      if (n < 1e-12) continue;
      const Eigen::Vector3d J = d / n;
      const double e = n - r;
      H += J * J.transpose();
      g += J * e;
    }
    const Eigen::Vector3d step = H.ldlt().solve(-g);
    if (!step.allFinite()) break;
    c += step;
    if (step.norm() < 1e-10) break;
  }
  return c;
}

SphereFit evaluate_sphere(const std::vector<Eigen::Vector3d>& cloud,
                          const std::vector<std::size_t>& candidates, const Eigen::Vector3d& c, double r,
                          double tol, std::vector<std::size_t>* inliers) {
  SphereFit fit;
  fit.centre = c;
  double sum2 = 0;
  for (std::size_t i : candidates) {
    const double e = (cloud[i] - c).norm() - r;
    if (std::abs(e) <= tol) {
      ++fit.inliers;
      sum2 += e * e;
      if (inliers) inliers->push_back(i);
    }
  }
  fit.rms_m = fit.inliers ? std::sqrt(sum2 / fit.inliers) : 0;
  return fit;
}

// The two centres of spheres of radius r through three points.
int centres_through(const Eigen::Vector3d& a, const Eigen::Vector3d& b, const Eigen::Vector3d& c, double r,
                    Eigen::Vector3d out[2]) {
  const Eigen::Vector3d ab = b - a, ac = c - a;
  const Eigen::Vector3d n = ab.cross(ac);
  const double n2 = n.squaredNorm();
  if (n2 < 1e-18) return 0;
  // Circumcentre of the triangle.
  const Eigen::Vector3d cc =
      a + (ac.squaredNorm() * n.cross(ab) + ab.squaredNorm() * ac.cross(n)) / (2.0 * n2);
  const double rho2 = (cc - a).squaredNorm();
  if (rho2 > r * r) return 0;
  const double h = std::sqrt(r * r - rho2);
  const Eigen::Vector3d nn = n / std::sqrt(n2);
  out[0] = cc + h * nn;
  out[1] = cc - h * nn;
  return 2;
}

}  // namespace

std::optional<SphereFit> fit_sphere_near(const std::vector<Eigen::Vector3d>& cloud,
                                         const Eigen::Vector3d& seed, double radius_m, double tolerance_m) {
  std::vector<Eigen::Vector3d> near;
  for (const auto& p : cloud)
    if ((p - seed).norm() < 2.0 * radius_m) near.push_back(p);
  if (near.size() < 4) return std::nullopt;
  Eigen::Vector3d c = refine_centre(near, seed, radius_m);
  std::vector<Eigen::Vector3d> in;
  for (const auto& p : near)
    if (std::abs((p - c).norm() - radius_m) <= tolerance_m) in.push_back(p);
  if (in.size() < 4) return std::nullopt;
  c = refine_centre(in, c, radius_m);
  std::vector<std::size_t> all(cloud.size());
  std::iota(all.begin(), all.end(), 0);
  return evaluate_sphere(cloud, all, c, radius_m, tolerance_m, nullptr);
}

std::vector<SphereFit> find_spheres(const std::vector<Eigen::Vector3d>& cloud, double radius_m,
                                    double tolerance_m, int min_inliers, int max_spheres,
                                    std::uint32_t seed) {
  std::vector<SphereFit> spheres;
  std::vector<std::size_t> remaining(cloud.size());
  std::iota(remaining.begin(), remaining.end(), 0);
  std::mt19937 rng(seed);
  const double reach2 = 4.0 * radius_m * radius_m;
  while (static_cast<int>(spheres.size()) < max_spheres &&
         static_cast<int>(remaining.size()) >= min_inliers) {
    SphereFit best;
    std::vector<std::size_t> best_near;
    for (int it = 0; it < 300; ++it) {
      const std::size_t i =
          remaining[std::uniform_int_distribution<std::size_t>(0, remaining.size() - 1)(rng)];
      std::vector<std::size_t> near;
      for (std::size_t k : remaining)
        if ((cloud[k] - cloud[i]).squaredNorm() < reach2) near.push_back(k);
      if (static_cast<int>(near.size()) < min_inliers) continue;
      for (int trial = 0; trial < 10; ++trial) {
        const std::size_t j = near[std::uniform_int_distribution<std::size_t>(0, near.size() - 1)(rng)];
        const std::size_t k = near[std::uniform_int_distribution<std::size_t>(0, near.size() - 1)(rng)];
        Eigen::Vector3d c[2];
        const int n = centres_through(cloud[i], cloud[j], cloud[k], radius_m, c);
        for (int m = 0; m < n; ++m) {
          const SphereFit f = evaluate_sphere(cloud, near, c[m], radius_m, tolerance_m, nullptr);
          if (f.inliers > best.inliers) {
            best = f;
            best_near = near;
          }
        }
      }
    }
    if (best.inliers < min_inliers) break;
    std::vector<std::size_t> inliers;
    evaluate_sphere(cloud, best_near, best.centre, radius_m, tolerance_m, &inliers);
    std::vector<Eigen::Vector3d> pts;
    for (std::size_t k : inliers) pts.push_back(cloud[k]);
    Eigen::Vector3d c = refine_centre(pts, best.centre, radius_m);
    inliers.clear();
    best = evaluate_sphere(cloud, best_near, c, radius_m, tolerance_m, &inliers);
    pts.clear();
    for (std::size_t k : inliers) pts.push_back(cloud[k]);
    best.centre = refine_centre(pts, c, radius_m);
    best = evaluate_sphere(cloud, best_near, best.centre, radius_m, tolerance_m, nullptr);
    spheres.push_back(best);
    // Everything on or inside this sphere is spent.
    std::vector<std::size_t> rest;
    for (std::size_t k : remaining)
      if ((cloud[k] - best.centre).norm() > radius_m + 3.0 * tolerance_m) rest.push_back(k);
    remaining.swap(rest);
  }
  return spheres;
}

namespace {

double sample(const cv::Mat& image, const cv::Point2d& p) {
  const double x = std::clamp(p.x, 0.0, image.cols - 1.001), y = std::clamp(p.y, 0.0, image.rows - 1.001);
  const int x0 = static_cast<int>(x), y0 = static_cast<int>(y);
  const double fx = x - x0, fy = y - y0;
  return (1 - fx) * (1 - fy) * image.at<unsigned char>(y0, x0) +
         fx * (1 - fy) * image.at<unsigned char>(y0, x0 + 1) +
         (1 - fx) * fy * image.at<unsigned char>(y0 + 1, x0) +
         fx * fy * image.at<unsigned char>(y0 + 1, x0 + 1);
}

}  // namespace

std::vector<cv::Point2d> sphere_image_centres(const cv::Mat& rectified, const cv::Matx34d& P,
                                              double min_area_px, double threshold) {
  cv::Mat mask;
  double otsu = 0;
  if (threshold < 0) {
    otsu = cv::threshold(rectified, mask, 0, 255, cv::THRESH_BINARY | cv::THRESH_OTSU);
  } else {
    cv::threshold(rectified, mask, threshold, 255, cv::THRESH_BINARY);
  }
  std::vector<std::vector<cv::Point>> contours;
  cv::findContours(mask, contours, cv::RETR_EXTERNAL, cv::CHAIN_APPROX_NONE);
  std::vector<cv::Point2d> centres;
  const double fx = P(0, 0), fy = P(1, 1), cx = P(0, 2), cy = P(1, 2);
  for (const auto& contour : contours) {
    if (contour.size() < 20 || cv::contourArea(contour) < min_area_px) continue;
    const cv::Rect box = cv::boundingRect(contour);
    if (box.x <= 1 || box.y <= 1 || box.br().x >= rectified.cols - 1 || box.br().y >= rectified.rows - 1)
      continue;
    const cv::RotatedRect rough = cv::fitEllipse(contour);
    // Sub-pixel outline: where the intensity crosses the threshold along the
    // line from the rough centre through each outline pixel.
    const double level = threshold < 0 ? otsu : threshold;
    std::vector<cv::Point2f> outline;
    for (const cv::Point& q : contour) {
      cv::Point2d dir = cv::Point2d(q) - cv::Point2d(rough.center);
      const double len = std::hypot(dir.x, dir.y);
      if (len < 1) continue;
      dir /= len;
      double previous = sample(rectified, cv::Point2d(q) - 2.0 * dir);
      for (double t = -2.0 + 0.05; t <= 2.0; t += 0.05) {
        const double v = sample(rectified, cv::Point2d(q) + t * dir);
        if (previous >= level && v < level) {
          const double f = (previous - level) / (previous - v);
          const cv::Point2d p = cv::Point2d(q) + (t - 0.05 + 0.05 * f) * dir;
          outline.emplace_back(static_cast<float>(p.x), static_cast<float>(p.y));
          break;
        }
        previous = v;
      }
    }
    if (outline.size() < 20) continue;
    const cv::RotatedRect e = cv::fitEllipse(outline);
    const double major = std::max(e.size.width, e.size.height), minor = std::min(e.size.width, e.size.height);
    if (minor < 0.6 * major) continue;  // not a sphere's outline
    const double angle = (e.size.width >= e.size.height ? e.angle : e.angle + 90.0) * CV_PI / 180.0;
    const cv::Point2d axis(std::cos(angle), std::sin(angle));
    const cv::Point2d ends[2] = {cv::Point2d(e.center) + axis * (major / 2),
                                 cv::Point2d(e.center) - axis * (major / 2)};
    // The cone's axis bisects its two generators along the major axis.
    Eigen::Vector3d bisector = Eigen::Vector3d::Zero();
    for (const cv::Point2d& p : ends)
      bisector += Eigen::Vector3d((p.x - cx) / fx, (p.y - cy) / fy, 1.0).normalized();
    centres.emplace_back(cx + fx * bisector.x() / bisector.z(), cy + fy * bisector.y() / bisector.z());
  }
  return centres;
}

std::vector<Eigen::Vector3d> stereo_sphere_centres(const cv::Mat& left_rect, const cv::Mat& right_rect,
                                                   const StereoCalibration& calibration, double min_area_px,
                                                   double max_row_difference_px) {
  const auto left = sphere_image_centres(left_rect, calibration.P_left, min_area_px);
  const auto right = sphere_image_centres(right_rect, calibration.P_right, min_area_px);
  std::vector<Eigen::Vector3d> points;
  std::vector<bool> used(right.size(), false);
  for (const cv::Point2d& l : left) {
    int best = -1;
    for (std::size_t k = 0; k < right.size(); ++k) {
      if (used[k] || std::abs(right[k].y - l.y) > max_row_difference_px || right[k].x >= l.x) continue;
      if (best < 0 || std::abs(right[k].y - l.y) < std::abs(right[static_cast<std::size_t>(best)].y - l.y)) {
        best = static_cast<int>(k);
      }
    }
    if (best < 0) continue;
    used[static_cast<std::size_t>(best)] = true;
    // Sub-pixel disparity matters here: triangulate in double precision.
    const cv::Point2d& r = right[static_cast<std::size_t>(best)];
    const cv::Vec4d h = calibration.Q * cv::Vec4d(l.x, l.y, l.x - r.x, 1.0);
    const Eigen::Vector3d p(h[0] / h[3], h[1] / h[3], h[2] / h[3]);
    if (p.allFinite() && p.z() > 0) points.push_back(p);
  }
  return points;
}

Alignment align_point_sets(const std::vector<Eigen::Vector3d>& from, const std::vector<Eigen::Vector3d>& to,
                           bool ordered) {
  Alignment a;
  const std::size_t n = from.size();
  if (n < 3 || to.size() < 3) {
    a.error = "at least 3 spheres are needed on each side (" + std::to_string(n) + " and " +
              std::to_string(to.size()) + " given): fewer points do not fix a rigid transform";
    return a;
  }
  if (to.size() != n) {
    a.error = "the two sides have different numbers of spheres (" + std::to_string(n) + " and " +
              std::to_string(to.size()) + ")";
    return a;
  }
  if (!ordered && n > 8) {
    a.error = "more than 8 spheres: give them in the same order on both sides";
    return a;
  }
  std::vector<int> perm(n);
  std::iota(perm.begin(), perm.end(), 0);
  double best = std::numeric_limits<double>::infinity(), second = best;
  std::vector<int> best_perm;
  Pose best_T;
  do {
    std::vector<Eigen::Vector3d> target;
    for (int k : perm) target.push_back(to[static_cast<std::size_t>(k)]);
    const auto T = horn(from, target);
    if (!T) continue;
    double sum = 0;
    for (std::size_t i = 0; i < n; ++i) sum += (*T * from[i] - target[i]).squaredNorm();
    const double rms = std::sqrt(sum / static_cast<double>(n));
    if (rms < best) {
      second = best;
      best = rms;
      best_perm = perm;
      best_T = *T;
    } else if (rms < second) {
      second = rms;
    }
  } while (!ordered && std::next_permutation(perm.begin(), perm.end()));
  if (best_perm.empty()) {
    a.error = "the spheres are collinear: their arrangement does not fix a rotation";
    return a;
  }
  if (!ordered && second < 3.0 * best + 1e-4) {
    a.error =
        "the sphere arrangement is nearly symmetric: two assignments fit about equally well; move a sphere";
    return a;
  }
  a.ok = true;
  a.T_to_from = best_T;
  a.match = best_perm;
  double sum = 0, sum2 = 0;
  for (std::size_t i = 0; i < n; ++i) {
    const double r = (best_T * from[i] - to[static_cast<std::size_t>(best_perm[i])]).norm();
    a.residuals_m.push_back(r);
    sum += r;
    sum2 += r * r;
  }
  a.rms_m = std::sqrt(sum2 / static_cast<double>(n));
  const double mean = sum / static_cast<double>(n);
  a.std_m = std::sqrt(std::max(0.0, sum2 / static_cast<double>(n) - mean * mean));
  return a;
}

}  // namespace vodom
