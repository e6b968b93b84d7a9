// Feature steps of the pipeline: Shi-Tomasi detection, temporal and stereo
// Lucas-Kanade, triangulation through Q. All in rectified pixel coordinates.
#pragma once

#include <vector>

#include <Eigen/Core>
#include <opencv2/core.hpp>

#include "core/params.h"

namespace vodom {

// New Shi-Tomasi corners, at most `max_corners`, none closer than
// `params.mask_radius_px` to any point of `existing`.
std::vector<cv::Point2f> detect(const cv::Mat& grey, const std::vector<cv::Point2f>& existing,
                                int max_corners, double min_distance_px,
                                const DetectParams& params);

// Per-point outcome of a Lucas-Kanade step: the new position and whether it is usable.
struct FlowResult {
  std::vector<cv::Point2f> points;
  std::vector<unsigned char> ok;
};

// Tracks `points` from image `from` to image `to`. Points leaving the image,
// LK failures and errors above params.max_error are marked not ok.
FlowResult track(const cv::Mat& from, const cv::Mat& to, const std::vector<cv::Point2f>& points,
                 const LkParams& params);

// Matches left-image points into the right image of a rectified pair; a match
// with non-positive disparity is marked not ok (it has no finite depth).
FlowResult match_stereo(const cv::Mat& left, const cv::Mat& right,
                        const std::vector<cv::Point2f>& points_left, const LkParams& params);

// (x, y, disparity) through the 4x4 reprojection matrix Q. Returns false for a
// point at infinity or behind the camera.
bool triangulate(const cv::Matx44d& Q, const cv::Point2f& left, const cv::Point2f& right,
                 Eigen::Vector3d& point);

}  // namespace vodom
