// Stereo calibration and odometer-to-scanner alignment: the in-memory form,
// the thesis' OpenCV FileStorage files (stereoCalibration.yml, stereoAlign.yml),
// and the constructors used by the replay drivers. Inside vodom every length is
// in metres; files may be in millimetres (the thesis' unit) or metres.
#pragma once

#include <opencv2/core.hpp>
#include <optional>
#include <stdexcept>
#include <string>

#include "core/types.h"

namespace vodom {

enum class LengthUnit { mm, m };

// Thrown by the load functions; the message names the file and the key.
class CalibrationError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

struct StereoCalibration {
  cv::Size image_size;  // 0x0 when the file does not say: taken from the first frame
  cv::Matx33d K_left = cv::Matx33d::eye();
  cv::Matx33d K_right = cv::Matx33d::eye();
  cv::Mat dist_left = cv::Mat::zeros(1, 5, CV_64F);  // k1 k2 p1 p2 k3 (or OpenCV's longer forms)
  cv::Mat dist_right = cv::Mat::zeros(1, 5, CV_64F);
  cv::Matx33d R_left = cv::Matx33d::eye();   // RL: raw left camera -> rectified left camera
  cv::Matx33d R_right = cv::Matx33d::eye();  // RR
  cv::Matx34d P_left;                        // PL: rectified projection, metres
  cv::Matx34d P_right;                       // PR
  cv::Matx44d Q;                             // (x, y, disparity, 1) -> homogeneous 3D, metres
  std::optional<double> rms_px;
  std::optional<cv::Matx33d> R;  // right camera relative to left (OpenCV stereoCalibrate convention)
  std::optional<cv::Vec3d> T;    // metres
  bool rectified_input = false;  // images arrive already rectified (KITTI): no remap needed

  double focal_px() const { return P_left(0, 0); }
  double baseline_m() const { return -P_right(0, 3) / P_right(0, 0); }
  // Horizontal field of view of the rectified left camera, degrees.
  double hfov_deg() const;
};

// Builds a calibration from raw intrinsics and extrinsics, computing the
// rectification with cv::stereoRectify (alpha 0: only valid pixels, so that the
// black border never yields features). R, T: right camera relative to left,
// p_right = R * p_left + T, metres.
StereoCalibration calibration_from_raw(const cv::Matx33d& K_left, const cv::Mat& dist_left,
                                       const cv::Matx33d& K_right, const cv::Mat& dist_right,
                                       const cv::Matx33d& R, const cv::Vec3d& T, cv::Size image_size);

// For images that are already rectified (KITTI): projection matrices only.
StereoCalibration calibration_from_rectified(const cv::Matx34d& P_left, const cv::Matx34d& P_right,
                                             cv::Size image_size);

StereoCalibration load_stereo_calibration(const std::string& path);
void save_stereo_calibration(const std::string& path, const StereoCalibration& calibration,
                             LengthUnit unit = LengthUnit::mm);

// Odometer-to-scanner alignment (stereoAlign.yml). Tvl maps scanner-frame
// points into the odometer frame, Tlv the reverse.
struct StereoAlignment {
  Pose T_odometer_scanner = Pose::Identity();  // Tvl
  Pose T_scanner_odometer = Pose::Identity();  // Tlv
};

StereoAlignment load_stereo_alignment(const std::string& path);
void save_stereo_alignment(const std::string& path, const StereoAlignment& alignment,
                           LengthUnit unit = LengthUnit::mm);

}  // namespace vodom
