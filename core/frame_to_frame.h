// The thesis' method (the `seed` profile; docs/product.md, "The thesis'
// method"): every frame is compared with the one before, Shi-Tomasi features
// tracked by Lucas-Kanade, matched into the right image, triangulated, and
// the 3D-3D motion (Horn, depth-weighted translation, one-pass rejection)
// integrated.
#pragma once

#include <vector>

#include "core/image.h"
#include "core/odometer.h"
#include "core/params.h"

namespace vodom {

// The thesis' values are the defaults.
struct FrameToFrameParams {
  DetectParams detect;
  LkParams temporal;  // previous left -> current left
  LkParams stereo{.max_level = 5, .window_px = 41, .max_iterations = 100, .epsilon_px = 0.005,
                  .max_error = 40.0};  // current left -> current right
  MotionParams motion;
};

class FrameToFrameOdometer final : public Odometer {
 public:
  FrameToFrameOdometer(StereoCalibration calibration, FrameToFrameParams params);

  OdometryResult process(const StereoFrame& frame) override;
  void reset_origin() override { T_origin_cam_ = Pose::Identity(); }
  void start_from(const Pose& T_origin_cam) override {
    T_origin_cam_ = T_origin_cam;
    prev_left_.release();
  }
  const Pose& pose() const override { return T_origin_cam_; }
  const StereoCalibration& calibration() const override { return calibration_; }
  const FrameToFrameParams& params() const { return params_; }

 private:
  struct Feature {
    cv::Point2f pixel;      // rectified left image
    Eigen::Vector3d point;  // left rectified camera frame, metres
  };

  // Stereo-matches and triangulates candidates, appending the good ones to features_.
  void add_features(const std::vector<cv::Point2f>& candidates, const cv::Mat& left, const cv::Mat& right);
  void detect_all(const cv::Mat& left, const cv::Mat& right);
  void replenish(const cv::Mat& left, const cv::Mat& right);
  void report_features(OdometryResult& result) const;

  StereoCalibration calibration_;
  FrameToFrameParams params_;
  RectificationMaps maps_;
  ImagePool pools_[2];  // rectified images, left and right
  cv::Mat prev_left_;
  std::vector<Feature> features_;
  Pose T_origin_cam_ = Pose::Identity();
  bool started_ = false;
};

}  // namespace vodom
