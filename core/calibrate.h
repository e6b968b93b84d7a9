// Stereo calibration from chessboard views: corner detection, single-camera
// and stereo calibration, rectification, with per-view errors and automatic
// exclusion of bad views (docs/product.md, "Calibration").
#pragma once

#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <vector>

#include "core/calibration.h"

namespace vodom {

// Sub-pixel inner corners of a chessboard with `inner` corners (columns x
// rows), or empty when the board is not found.
std::optional<std::vector<cv::Point2f>> find_chessboard(const cv::Mat& image, cv::Size inner);

struct ChessboardView {
  std::string name;
  std::vector<cv::Point2f> left, right;  // same corner order in both
};

struct CalibrateParams {
  cv::Size inner{9, 6};
  double square_m = 0.025;
  int min_views = 5;
  // A view whose reprojection error exceeds this multiple of the median (and
  // at least `min_exclusion_px`) is excluded and the calibration repeated.
  double exclusion_factor = 3.0;
  double min_exclusion_px = 0.5;
};

struct ViewError {
  std::string name;
  double left_px = 0, right_px = 0;  // RMS reprojection error of the view
  bool excluded = false;
};

struct CalibrateResult {
  bool ok = false;
  std::string error;  // why not, when !ok
  StereoCalibration calibration;
  double rms_px = 0;  // stereo reprojection RMS over the used views
  std::vector<ViewError> views;
  std::vector<std::string> messages;  // one per excluded view
  int used_views = 0;
  // Mean |y_left - y_right| of the rectified corners: 0 when rows agree.
  double rectified_row_error_px = 0;
};

CalibrateResult calibrate_stereo(const std::vector<ChessboardView>& views, cv::Size image_size,
                                 const CalibrateParams& params);

}  // namespace vodom
