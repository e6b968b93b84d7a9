// Image preparation: conversion to 8-bit grey and rectification.
#pragma once

#include <opencv2/core.hpp>

#include "core/calibration.h"

namespace vodom {

// 8-bit single-channel view of any 8/16-bit grey or colour image (16-bit is
// scaled by its full range, colour converted with the usual luma weights).
cv::Mat to_grey8(const cv::Mat& image);

// Precomputed undistort+rectify lookup tables for both cameras.
struct RectificationMaps {
  cv::Size size;
  cv::Mat left_x, left_y, right_x, right_y;  // fixed-point maps (CV_16SC2 + CV_16UC1)
  bool identity = false;                     // input already rectified
};

RectificationMaps make_rectification_maps(const StereoCalibration& calibration, cv::Size size);

// Returns the rectified grey image of one camera.
cv::Mat rectify_left(const RectificationMaps& maps, const cv::Mat& grey);
cv::Mat rectify_right(const RectificationMaps& maps, const cv::Mat& grey);

}  // namespace vodom
