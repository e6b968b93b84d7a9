// The thesis' per-frame loop (docs/product.md, "The thesis' method", steps 1-9).
#include "core/frame_to_frame.h"

#include <algorithm>

#include "core/features.h"

namespace vodom {

FrameToFrameOdometer::FrameToFrameOdometer(StereoCalibration calibration, FrameToFrameParams params)
    : calibration_(std::move(calibration)), params_(std::move(params)) {}

void FrameToFrameOdometer::add_features(const std::vector<cv::Point2f>& candidates, const cv::Mat& left,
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

void FrameToFrameOdometer::detect_all(const cv::Mat& left, const cv::Mat& right) {
  features_.clear();
  add_features(detect(left, {}, params_.detect.initial_max_corners, params_.detect.initial_min_distance_px,
                      params_.detect),
               left, right);
}

void FrameToFrameOdometer::replenish(const cv::Mat& left, const cv::Mat& right) {
  if (static_cast<int>(features_.size()) > params_.detect.replenish_below) return;
  std::vector<cv::Point2f> existing;
  existing.reserve(features_.size());
  for (const Feature& f : features_) existing.push_back(f.pixel);
  add_features(detect(left, existing, params_.detect.batch_max_corners, params_.detect.batch_min_distance_px,
                      params_.detect),
               left, right);
}

void FrameToFrameOdometer::report_features(OdometryResult& result) const {
  result.T_origin_cam = T_origin_cam_;
  result.features = static_cast<int>(features_.size());
  result.feature_views.reserve(features_.size());
  for (const Feature& f : features_) result.feature_views.push_back({f.pixel, f.point.z()});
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

OdometryResult FrameToFrameOdometer::process(const StereoFrame& frame) {
  OdometryResult result = result_for(frame, T_origin_cam_);
  cv::Mat grey[2];
  if (!grey_pair(frame, grey)) {
    result.state = started_ ? TrackingState::lost : TrackingState::initializing;
    return result;
  }
  if (maps_.size != grey[0].size()) {
    maps_ = make_rectification_maps(calibration_, grey[0].size());
    prev_left_.release();
  }
  if (frame.discontinuity && started_) {
    // Frames from before the gap are no reference: start again where we are.
    result.segment_start = true;
    prev_left_.release();
  }
  // The thesis' images have no margin: its detector and tracker read them
  // through OpenCV's border rules, and a margin would expose it to them.
  cv::Mat rectified[2];
  for (int i = 0; i < 2; ++i) {
    rectified[i] = pools_[i].acquire(grey[0].size(), 0);
    rectify_into(maps_, i == 1, grey[i], rectified[i]);
  }
  result.rectified_left = rectified[0];
  const cv::Mat& left = rectified[0];
  const cv::Mat& right = rectified[1];

  if (prev_left_.empty()) {
    detect_all(left, right);
    started_ = true;
    prev_left_ = left;
    result.state = TrackingState::initializing;
    result.motion = MotionStatus::ok;
    report_features(result);
    return result;
  }

  // Temporal tracking of every feature that has a 3D point in the previous frame.
  std::vector<cv::Point2f> previous_pixels;
  previous_pixels.reserve(features_.size());
  for (const Feature& f : features_) previous_pixels.push_back(f.pixel);
  const FlowResult temporal = vodom::track(prev_left_, left, previous_pixels, params_.temporal);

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
  report_features(result);
  return result;
}

}  // namespace vodom
