// The thesis' precision check: stereo points on a flat panel, their best-fit
// plane and the spread of point-to-plane distances; over several distances,
// the fit sigma(z) = a z^2 that stereo geometry predicts.
#pragma once

#include <opencv2/core.hpp>
#include <optional>
#include <vector>

#include "core/calibration.h"
#include "core/frame_to_frame.h"

namespace vodom {

struct PanelPrecision {
  int points = 0;
  double mean_depth_m = 0;
  double mean_abs_m = 0;  // mean |point-to-plane distance|
  double std_m = 0;       // standard deviation of the distances
};

// Features inside `region` of a rectified pair, matched and triangulated as
// the odometer does; empty with fewer than 10 points.
std::optional<PanelPrecision> panel_precision(const cv::Mat& left_rect, const cv::Mat& right_rect,
                                              const StereoCalibration& calibration, const cv::Rect& region,
                                              const FrameToFrameParams& params = {});

// Least-squares a in sigma = a z^2 over (z, sigma) pairs.
double fit_depth_squared(const std::vector<std::pair<double, double>>& depth_sigma);

}  // namespace vodom
