// The stereo odometer: one call per stereo pair, returning a result that carries its status.
//
// Frame convention: the pose T_origin_cam is the left rectified camera (x right,
// y down, z forward) expressed in the frame of the same camera at the first
// processed frame (or at the last reset): p_origin = T_origin_cam * p_cam. Each
// step's motion T_prev_cur maps points of the current frame into the previous
// one, and T_origin_cam(k) = T_origin_cam(k-1) * T_prev_cur(k).
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <deque>
#include <opencv2/core.hpp>
#include <unordered_map>
#include <utility>
#include <vector>

#include "core/bundle_adjustment.h"
#include "core/calibration.h"
#include "core/features.h"
#include "core/image.h"
#include "core/motion.h"
#include "core/params.h"
#include "core/stereo_motion.h"
#include "core/types.h"

namespace vodom {

enum class TrackingState { initializing, tracking, lost };

const char* to_string(TrackingState state);

// A feature as the operator would see it: position in the rectified left image and depth.
struct FeatureView {
  cv::Point2f pixel;
  double depth_m;
};

struct OdometryResult {
  std::int64_t index = 0;
  std::int64_t t_ns = 0;
  TrackingState state = TrackingState::initializing;
  // Outcome of this frame's motion estimate; on anything but ok the pose is held.
  MotionStatus motion = MotionStatus::too_few_points;
  Pose T_origin_cam = Pose::Identity();
  Pose T_prev_cur = Pose::Identity();
  int tracked = 0;              // features carried over from the previous frame with a new 3D point
  int inliers = 0;              // of those, used by the final motion estimate
  int features = 0;             // features with a 3D point after replenishment, for the next frame
  double residual_rms_m = 0.0;  // previous_frame method: 3D residual of the inliers
  double residual_px = 0.0;     // keyframe method: reprojection error of the inliers
  double sigma_m = 0.0;         // keyframe method: estimated 1-sigma of the position, this frame
  bool keyframe = false;        // keyframe method: this frame became the reference
  bool segment_start = false;   // after a gap in the stream: a new start from the held pose
  // 0 (no usable estimate) .. 1 (many well-agreeing points).
  double quality = 0.0;
  std::vector<FeatureView> feature_views;
  cv::Mat rectified_left;  // the image the features refer to (shared, do not modify)
};

class Odometer {
 public:
  Odometer(StereoCalibration calibration, Params params);

  // Processes one stereo pair (raw images unless the calibration says they are
  // already rectified). Never throws on image content: degenerate input is
  // reported in the result and the pose is held.
  OdometryResult process(const StereoFrame& frame);

  // The current pose becomes the new origin; tracking continues.
  void reset_origin();

  const Params& params() const { return params_; }
  const StereoCalibration& calibration() const { return calibration_; }
  const Pose& pose() const { return T_origin_cam_; }

 private:
  // The keyframe method's reference: its rectified pyramids and features.
  struct Track {
    std::uint64_t landmark;  // the same scene point across keyframes
    StereoObservation ref;   // in the keyframe
    Eigen::Vector3d point;   // in the keyframe's camera frame
    StereoObservation last;  // where it was last seen
  };
  struct Keyframe {
    Pyramid left, right;
    double brightness[2] = {0, 0};  // mean grey level of the valid pixels
    std::vector<Track> tracks;
    Pose T_origin_kf = Pose::Identity();
    std::size_t initial_tracks = 0;
  };

  OdometryResult process_previous_frame(OdometryResult result, const cv::Mat& left, const cv::Mat& right);
  OdometryResult process_keyframe(OdometryResult result, const cv::Mat grey[2], cv::Mat rectified[2]);
  using Sighting = std::pair<std::uint64_t, StereoObservation>;  // landmark, where seen
  // The last keyframes with what they saw, for the windowed bundle adjustment.
  struct WindowEntry {
    Pose T_origin_kf;
    std::vector<Sighting> sightings;
  };

  // The current frame becomes the keyframe at T_origin_cam_, keeping `carried`
  // (observed in this frame) and adding grid detections in the empty cells;
  // `connected` says whether it shares landmarks with the keyframes before.
  void make_keyframe(Pyramid left, Pyramid right, const double brightness[2],
                     const std::vector<Sighting>& carried, bool connected);
  // The bundle adjustment of the window, computed (adjust_window, which
  // changes nothing) and then taken: the window's keyframes and the current
  // keyframe's points are refined, and the current pose moves with the
  // newest keyframe.
  struct WindowAdjustment {
    BundleProblem problem;
    std::unordered_map<std::uint64_t, int> index;  // landmark -> point
    BundleReport report;
  };
  WindowAdjustment adjust_window() const;
  void apply_adjustment(const WindowAdjustment& adjustment);

  struct Feature {
    cv::Point2f pixel;      // rectified left image
    Eigen::Vector3d point;  // left rectified camera frame, metres
  };

  // Rectification maps, valid masks and the working buffers for images of `size`.
  void ensure_maps(cv::Size size);
  int image_margin() const;  // of the rectified images, on every side
  // The keyframe method's pyramids serve the temporal and the stereo step:
  // as deep as either needs, with a border for the wider of their windows.
  LkParams pyramid_params() const;
  // Stereo-matches and triangulates candidates, appending the good ones to features_.
  void add_features(const std::vector<cv::Point2f>& candidates, const cv::Mat& left, const cv::Mat& right);
  void detect_all(const cv::Mat& left, const cv::Mat& right);
  void replenish(const cv::Mat& left, const cv::Mat& right);

  StereoCalibration calibration_;
  Params params_;
  RectificationMaps maps_;
  cv::Mat prev_left_;
  std::vector<Feature> features_;
  Pose T_origin_cam_ = Pose::Identity();
  bool started_ = false;

  // Keyframe method.
  RectifiedRig rig_;
  cv::Mat valid_left_, valid_right_;  // rectified pixels that see the scene, less a border
  Keyframe keyframe_;
  Pyramid spare_[2];    // buffers for the next frame's pyramids
  ImagePool pools_[2];  // rectified images, left and right
  bool have_keyframe_ = false;
  Pose T_kf_last_ = Pose::Identity();   // the last good estimate
  Pose T_last_cur_ = Pose::Identity();  // constant-velocity prediction of the next step
  std::uint64_t frames_ = 0;            // seeds the RANSAC sampling
  std::uint64_t next_landmark_ = 0;
  std::deque<WindowEntry> window_;
};

}  // namespace vodom
