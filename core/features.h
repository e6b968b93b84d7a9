// Feature steps of the pipeline: Shi-Tomasi detection, temporal and stereo
// Lucas-Kanade, triangulation through Q. All in rectified pixel coordinates.
#pragma once

#include <Eigen/Core>
#include <opencv2/core.hpp>
#include <vector>

#include "core/params.h"

namespace vodom {

// New Shi-Tomasi corners, at most `max_corners`, none closer than
// `params.mask_radius_px` to any point of `existing`.
std::vector<cv::Point2f> detect(const cv::Mat& grey, const std::vector<cv::Point2f>& existing,
                                int max_corners, double min_distance_px, const DetectParams& params);

// Per-point outcome of a Lucas-Kanade step: the new position and whether it is usable.
struct FlowResult {
  std::vector<cv::Point2f> points;
  std::vector<unsigned char> ok;
  // track_checked: the light varied across the image, and every track was
  // refined with its patch's own gain and offset.
  bool photometric = false;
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

// --- Steps of the keyframe method, on shared image pyramids ---

// One Lucas-Kanade pyramid of an image, with its derivatives, built once per
// image and used by every tracking and matching step of that image.
struct Pyramid {
  std::vector<cv::Mat> levels;  // OpenCV's layout: image, derivatives, image, ...
  int max_level = 0;
  cv::Size size;
  cv::Size window;  // the window it was built for: its images' and derivatives' margin
  // Whether every level's derivatives are there (`build_pyramid`); after
  // `build_pyramid_images`, only those of the base level around the points
  // given to `derivatives_around`, until `complete_derivatives`.
  bool complete = false;
  std::vector<cv::Mat> images;  // the levels' images alone (build_pyramid_images' buffers)
  const cv::Mat& image(int level) const { return levels[static_cast<std::size_t>(level) * 2]; }
  bool empty() const { return levels.empty(); }
};

// Builds into `pyramid`, reusing its buffers. `grey` is used in place (not
// copied) when it is a view with a margin of at least the window around it.
void build_pyramid(const cv::Mat& grey, const LkParams& params, Pyramid& pyramid);

// The same pyramid's images, without its derivatives: a frame's pyramid is
// the target of its tracks, and the source only of their way back, at the
// base level from where they arrived. Those few patches' derivatives
// (`derivatives_around`) cost a fraction of the image's (at 1280x1024, 0.7
// ms per image), and only a frame that becomes a keyframe needs them all
// (`complete_derivatives`). Either way the derivatives are OpenCV's own,
// bit for bit.
void build_pyramid_images(const cv::Mat& grey, const LkParams& params, Pyramid& pyramid);

// The base level's derivatives where Lucas-Kanade with a `window_px` window
// reads them for a track starting at each of `points`. Nothing to do on a
// complete pyramid.
void derivatives_around(Pyramid& pyramid, const std::vector<cv::Point2f>& points, int window_px);

// Every level's derivatives, as `build_pyramid` makes them, from its images.
void complete_derivatives(Pyramid& pyramid);

// How much the light's change from `from` to `to` differs across the
// image, where each ok track's patch (`window_px` square, scaled by
// `scales` in `to` where given) is seen at `points` and at `tracked`: the
// robust deviation (1.4826 median absolute deviation) of the log ratios of
// the patches' mean grey levels. A change of exposure or of the whole
// room's light gives about 0; bands of a rolling shutter under mains light
// give their depth. 0 with fewer than 20 tracks to judge by.
double light_variation(const cv::Mat& from, const cv::Mat& to, const std::vector<cv::Point2f>& points,
                       const std::vector<cv::Point2f>& tracked, const std::vector<unsigned char>& ok,
                       const std::vector<float>& scales, int window_px);

// Tracks `points` of `from` into `to`, starting at `guesses`, then back again;
// a point is ok when both directions converge, stay inside `valid_to` (the
// valid pixels of the target) and the round trip lands within `round_trip_px`.
//
// `scales` (optional, one per point): how much larger each point's
// surroundings appear in `to` than in `from`. Where that differs from 1, the
// forward result is refined at full resolution against the patch of `from`
// sampled at that scale, instead of the shifted square window.
// `to` may be `build_pyramid_images`' (its derivatives are filled in where the way back needs them).
FlowResult track_checked(const Pyramid& from, Pyramid& to, const std::vector<cv::Point2f>& points,
                         const std::vector<cv::Point2f>& guesses, const LkParams& params,
                         double round_trip_px, const cv::Mat& valid_to,
                         const std::vector<float>& scales = {});

// The refinement of `track_checked`: Gauss-Newton on the translation of the
// patch of `from` around `point`, scaled by `scale` into `to`, from `start`.
// False when the patch leaves an image, is flat, or the solution wanders
// more than a pixel from `start`.
// With `photometric`, the patch's gain and offset are estimated with its
// position (light that changes across the image: a rolling shutter's bands
// under mains light, a shadow).
bool refine_scaled(const cv::Mat& from, const cv::Mat& to, cv::Point2f point, float scale, int window_px,
                   int iterations, double epsilon, cv::Point2f& start, bool photometric = false);

// The deviation of an image's noise in grey levels, from the pixels of
// every fourth row that `valid` (of the image's size; empty: all) marks:
// Immerkaer's plane-cancelling mask, its median magnitude.
double estimate_noise_sigma(const cv::Mat& grey, const cv::Mat& valid);

// New features in the grid cells that hold none of `existing`, inside
// `valid` (255 = usable), one per cell at most. GridPass::clear: the
// strongest FAST corner of each such cell if it is not flat; the cost is one
// FAST pass over the image, whatever the scene. GridPass::weak: the best
// point at the pyramid's weak_level if it stands out of the noise there
// (weak texture; matched four times less precisely, so the odometer asks for
// these only where clear corners are too few). `noise_sigma` is the noise of
// the base image in grey levels (0: no weak pass). `cell_rows` limits the
// work to those rows of cells (and the band of the image they cover); bands
// that split the rows find together what one call finds.
enum class GridPass { clear, weak };
std::vector<cv::Point2f> detect_grid(const Pyramid& pyramid, const cv::Mat& valid,
                                     const std::vector<cv::Point2f>& existing, const GridParams& params,
                                     double noise_sigma, GridPass pass = GridPass::clear,
                                     cv::Range cell_rows = cv::Range::all());

// Stereo matches of left points in a rectified pair: zero-mean NCC search
// along the same row over [min_disparity, max_disparity] at a coarse level,
// Lucas-Kanade refinement at full resolution, then the rectified epipolar
// checks (row agreement, disparity range) and a left-right round trip.
FlowResult match_stereo_rectified(const Pyramid& left, const Pyramid& right,
                                  const std::vector<cv::Point2f>& points, double min_disparity,
                                  double max_disparity, const CheckParams& checks, const LkParams& params,
                                  const cv::Mat& valid_right);

}  // namespace vodom
