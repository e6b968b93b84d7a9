// Panel precision with the odometer's own detection, matching and triangulation.
#include "core/precision.h"

#include <opencv2/imgproc.hpp>

#include "core/features.h"
#include "core/geometry_fit.h"

namespace vodom {

std::optional<PanelPrecision> panel_precision(const cv::Mat& left_rect, const cv::Mat& right_rect,
                                              const StereoCalibration& calibration, const cv::Rect& region,
                                              const FrameToFrameParams& params) {
  const cv::Rect r = region & cv::Rect(0, 0, left_rect.cols, left_rect.rows);
  if (r.area() <= 0) return std::nullopt;
  std::vector<cv::Point2f> corners;
  cv::goodFeaturesToTrack(left_rect(r), corners, 2000, params.detect.quality, 5.0, cv::noArray(),
                          std::min(params.detect.block_size_px, 9), false);
  for (auto& c : corners) c += cv::Point2f(static_cast<float>(r.x), static_cast<float>(r.y));
  const FlowResult match = match_stereo(left_rect, right_rect, corners, params.stereo);
  std::vector<Eigen::Vector3d> points;
  for (std::size_t i = 0; i < corners.size(); ++i) {
    Eigen::Vector3d p;
    if (match.ok[i] && triangulate(calibration.Q, corners[i], match.points[i], p)) points.push_back(p);
  }
  if (points.size() < 10) return std::nullopt;
  const auto plane = fit_plane(points);
  if (!plane) return std::nullopt;
  PanelPrecision out;
  out.points = static_cast<int>(points.size());
  for (const auto& p : points) out.mean_depth_m += p.z();
  out.mean_depth_m /= static_cast<double>(points.size());
  out.mean_abs_m = plane->mean_abs_m;
  out.std_m = plane->std_m;
  return out;
}

double fit_depth_squared(const std::vector<std::pair<double, double>>& depth_sigma) {
  double num = 0, den = 0;
  for (const auto& [z, s] : depth_sigma) {
    num += s * z * z;
    den += z * z * z * z;
  }
  return den > 0 ? num / den : 0.0;
}

}  // namespace vodom
