// Shi-Tomasi and Lucas-Kanade through OpenCV, with the thesis' rejection rules.
#include "core/features.h"

#include <cmath>
#include <opencv2/imgproc.hpp>
#include <opencv2/video/tracking.hpp>

namespace vodom {

std::vector<cv::Point2f> detect(const cv::Mat& grey, const std::vector<cv::Point2f>& existing,
                                int max_corners, double min_distance_px,
                                const DetectParams& params) {
  std::vector<cv::Point2f> corners;
  if (grey.empty() || max_corners <= 0) return corners;
  cv::Mat mask(grey.size(), CV_8U, cv::Scalar(255));
  const int radius = static_cast<int>(std::lround(params.mask_radius_px));
  for (const cv::Point2f& p : existing) {
    cv::circle(mask, cv::Point(cvRound(p.x), cvRound(p.y)), radius, cv::Scalar(0), cv::FILLED);
  }
  cv::goodFeaturesToTrack(grey, corners, max_corners, params.quality, min_distance_px, mask,
                          params.block_size_px, false);
  return corners;
}

namespace {

bool inside(const cv::Point2f& p, const cv::Size& size) {
  return std::isfinite(p.x) && std::isfinite(p.y) && p.x >= 0 && p.y >= 0 &&
         p.x <= static_cast<float>(size.width - 1) && p.y <= static_cast<float>(size.height - 1);
}

FlowResult lucas_kanade(const cv::Mat& from, const cv::Mat& to,
                        const std::vector<cv::Point2f>& points, const LkParams& params) {
  FlowResult result;
  if (points.empty()) return result;
  std::vector<unsigned char> status;
  std::vector<float> error;
  const cv::TermCriteria criteria(cv::TermCriteria::COUNT | cv::TermCriteria::EPS,
                                  params.max_iterations, params.epsilon);
  cv::calcOpticalFlowPyrLK(from, to, points, result.points, status, error,
                           cv::Size(params.window_px, params.window_px), params.max_level,
                           criteria, 0, params.min_eigen);
  result.ok.resize(points.size());
  for (std::size_t i = 0; i < points.size(); ++i) {
    result.ok[i] = status[i] != 0 && error[i] <= params.max_error && inside(result.points[i], to.size());
  }
  return result;
}

}  // namespace

FlowResult track(const cv::Mat& from, const cv::Mat& to, const std::vector<cv::Point2f>& points,
                 const LkParams& params) {
  return lucas_kanade(from, to, points, params);
}

FlowResult match_stereo(const cv::Mat& left, const cv::Mat& right,
                        const std::vector<cv::Point2f>& points_left, const LkParams& params) {
  FlowResult result = lucas_kanade(left, right, points_left, params);
  for (std::size_t i = 0; i < result.ok.size(); ++i) {
    if (points_left[i].x - result.points[i].x <= 0.0f) result.ok[i] = 0;
  }
  return result;
}

bool triangulate(const cv::Matx44d& Q, const cv::Point2f& left, const cv::Point2f& right,
                 Eigen::Vector3d& point) {
  const double disparity = static_cast<double>(left.x) - static_cast<double>(right.x);
  const cv::Vec4d h = Q * cv::Vec4d(left.x, left.y, disparity, 1.0);
  if (!(std::abs(h[3]) > 1e-12)) return false;
  point = Eigen::Vector3d(h[0], h[1], h[2]) / h[3];
  return point.allFinite() && point.z() > 0.0;
}

}  // namespace vodom
