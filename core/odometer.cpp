// The per-frame loop of the odometer (SPEC.md section 2).
#include "core/odometer.h"

#include <algorithm>
#include <cmath>

#include "core/features.h"

namespace vodom {

const char* to_string(TrackingState state) {
  switch (state) {
    case TrackingState::initializing: return "initializing";
    case TrackingState::tracking: return "tracking";
    case TrackingState::lost: return "lost";
  }
  return "unknown";
}

Odometer::Odometer(StereoCalibration calibration, Params params)
    : calibration_(std::move(calibration)), params_(std::move(params)) {}

void Odometer::reset_origin() { T_origin_cam_ = Pose::Identity(); }

void Odometer::ensure_maps(cv::Size size) {
  if (maps_.size == size) return;
  maps_ = make_rectification_maps(calibration_, size);
}

void Odometer::add_features(const std::vector<cv::Point2f>& candidates, const cv::Mat& left,
                            const cv::Mat& right) {
  if (candidates.empty()) return;
  const FlowResult match = match_stereo(left, right, candidates, params_.stereo);
  for (std::size_t i = 0; i < candidates.size(); ++i) {
    Eigen::Vector3d point;
    if (match.ok[i] && triangulate(calibration_.Q, candidates[i], match.points[i], point)) {
      features_.push_back({candidates[i], point});
    }
  }
}

void Odometer::detect_all(const cv::Mat& left, const cv::Mat& right) {
  features_.clear();
  add_features(detect(left, {}, params_.detect.initial_max_corners,
                      params_.detect.initial_min_distance_px, params_.detect),
               left, right);
}

void Odometer::replenish(const cv::Mat& left, const cv::Mat& right) {
  if (static_cast<int>(features_.size()) > params_.detect.replenish_below) return;
  std::vector<cv::Point2f> existing;
  existing.reserve(features_.size());
  for (const Feature& f : features_) existing.push_back(f.pixel);
  add_features(detect(left, existing, params_.detect.batch_max_corners,
                      params_.detect.batch_min_distance_px, params_.detect),
               left, right);
}

namespace {

// More points and a smaller residual relative to their depth mean a better estimate.
double quality_of(int inliers, int tracked, double residual_rms_m) {
  if (inliers < 3 || tracked <= 0) return 0.0;
  const double support = std::min(1.0, inliers / 100.0);
  const double agreement = static_cast<double>(inliers) / tracked;
  const double precision = 1.0 / (1.0 + residual_rms_m / 0.02);
  return support * agreement * precision;
}

}  // namespace

OdometryResult Odometer::process(const StereoFrame& frame) {
  OdometryResult result;
  result.index = frame.index;
  result.t_ns = frame.t_ns;
  result.T_origin_cam = T_origin_cam_;

  const cv::Mat grey_left = to_grey8(frame.left);
  const cv::Mat grey_right = to_grey8(frame.right);
  if (grey_left.empty() || grey_right.empty() || grey_left.size() != grey_right.size()) {
    result.state = started_ ? TrackingState::lost : TrackingState::initializing;
    result.motion = MotionStatus::too_few_points;
    return result;
  }
  ensure_maps(grey_left.size());
  const cv::Mat left = rectify_left(maps_, grey_left);
  const cv::Mat right = rectify_right(maps_, grey_right);
  result.rectified_left = left;

  if (!started_ || prev_left_.empty() || prev_left_.size() != left.size()) {
    detect_all(left, right);
    started_ = true;
    prev_left_ = left;
    result.state = TrackingState::initializing;
    result.motion = MotionStatus::ok;
    result.features = static_cast<int>(features_.size());
    for (const Feature& f : features_) result.feature_views.push_back({f.pixel, f.point.z()});
    return result;
  }

  // Temporal tracking of every feature that has a 3D point in the previous frame.
  std::vector<cv::Point2f> previous_pixels;
  previous_pixels.reserve(features_.size());
  for (const Feature& f : features_) previous_pixels.push_back(f.pixel);
  const FlowResult temporal = track(prev_left_, left, previous_pixels, params_.temporal);

  std::vector<cv::Point2f> tracked_pixels;
  std::vector<Eigen::Vector3d> tracked_prev_points;
  for (std::size_t i = 0; i < features_.size(); ++i) {
    if (!temporal.ok[i]) continue;
    tracked_pixels.push_back(temporal.points[i]);
    tracked_prev_points.push_back(features_[i].point);
  }

  // Stereo matching and triangulation in the current pair.
  const FlowResult stereo = match_stereo(left, right, tracked_pixels, params_.stereo);
  std::vector<Feature> current;
  std::vector<Eigen::Vector3d> points_prev, points_cur;
  for (std::size_t i = 0; i < tracked_pixels.size(); ++i) {
    Eigen::Vector3d point;
    if (!stereo.ok[i] || !triangulate(calibration_.Q, tracked_pixels[i], stereo.points[i], point)) {
      continue;
    }
    current.push_back({tracked_pixels[i], point});
    points_prev.push_back(tracked_prev_points[i]);
    points_cur.push_back(point);
  }
  result.tracked = static_cast<int>(current.size());

  const MotionEstimate motion = estimate_motion(points_prev, points_cur, params_.motion);
  result.motion = motion.status;
  prev_left_ = left;
  if (motion.status == MotionStatus::ok && motion.T_prev_cur.matrix().allFinite()) {
    T_origin_cam_ = accumulate(T_origin_cam_, motion.T_prev_cur);
    result.T_prev_cur = motion.T_prev_cur;
    result.inliers = motion.inliers;
    result.residual_rms_m = motion.residual_rms_m;
    result.state = TrackingState::tracking;
    result.quality = quality_of(motion.inliers, result.tracked, motion.residual_rms_m);
    features_ = std::move(current);
    replenish(left, right);
  } else {
    // Not enough evidence: hold the pose and start over from this frame.
    result.state = TrackingState::lost;
    detect_all(left, right);
  }
  result.T_origin_cam = T_origin_cam_;
  result.features = static_cast<int>(features_.size());
  result.feature_views.reserve(features_.size());
  for (const Feature& f : features_) result.feature_views.push_back({f.pixel, f.point.z()});
  return result;
}

}  // namespace vodom
