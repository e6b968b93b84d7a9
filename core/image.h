// Image preparation: conversion to 8-bit grey and rectification.
#pragma once

#include <opencv2/core.hpp>
#include <vector>

#include "core/calibration.h"

namespace vodom {

// 8-bit single-channel view of any 8/16-bit grey or colour image (16-bit is
// scaled by its full range, colour converted with the usual luma weights).
cv::Mat to_grey8(const cv::Mat& image);

// Both images of a frame in 8-bit grey; false when one is missing or their
// sizes differ (the odometers then hold the pose).
bool grey_pair(const StereoFrame& frame, cv::Mat grey[2]);

// Precomputed undistort+rectify lookup tables for both cameras.
struct RectificationMaps {
  cv::Size size;
  cv::Mat left_x, left_y, right_x, right_y;  // fixed-point maps (CV_16SC2 + CV_16UC1)
  bool identity = false;                     // input already rectified
};

RectificationMaps make_rectification_maps(const StereoCalibration& calibration, cv::Size size);

// cv::remap(src, dst, map_xy, map_fraction, INTER_LINEAR, BORDER_CONSTANT, 0)
// for 8-bit grey images and fixed-point maps (CV_16SC2 + CV_16UC1), with the
// same result bit for bit; faster where the processor has AVX2
// (`remap_has_fast_path`), cv::remap itself elsewhere. Other image or map
// types go to cv::remap too.
void remap_bilinear(const cv::Mat& src, const cv::Mat& map_xy, const cv::Mat& map_fraction, cv::Mat& dst);
bool remap_has_fast_path();

// Returns the rectified grey image of one camera.
cv::Mat rectify_left(const RectificationMaps& maps, const cv::Mat& grey);
cv::Mat rectify_right(const RectificationMaps& maps, const cv::Mat& grey);
// The same, written into `out` (which keeps its buffer when it has the right size).
void rectify_into(const RectificationMaps& maps, bool right_camera, const cv::Mat& grey, cv::Mat& out);

// 8-bit images with a zero margin around them, reused once nobody else holds
// them: a frame's images are handed out with its result and may be kept
// (by a display, say) for as long as the holder likes. Reuse matters because
// fresh megapixel buffers cost page faults every frame.
class ImagePool {
 public:
  // A `size` view into a buffer with `border` pixels of margin on every side.
  cv::Mat acquire(cv::Size size, int border);

 private:
  std::vector<cv::Mat> buffers_;  // whole buffers; the view handed out shares one
};

}  // namespace vodom
