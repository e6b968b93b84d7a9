// Every parameter of the odometer, in plain structs with named defaults.
// Params::seed() is the thesis' method with the thesis' values (SPEC.md section 2).
#pragma once

#include <string>

namespace vodom {

// Pyramidal Lucas-Kanade settings.
struct LkParams {
  int max_level = 3;        // pyramid levels above the base image (OpenCV maxLevel)
  int window_px = 21;       // square search window side
  int max_iterations = 100;
  double epsilon = 0.001;   // stop when the update is smaller (pixels)
  double max_error = 30.0;  // reject when OpenCV's mean absolute patch difference exceeds this
  // Reject when the patch's minimum gradient eigenvalue (OpenCV's normalisation)
  // is below this: a flat patch carries no position information. OpenCV's default.
  double min_eigen = 1e-4;
};

// Shi-Tomasi detection with the thesis' mask-and-small-batch replenishment.
struct DetectParams {
  int initial_max_corners = 1200;     // at start-up (and after a loss)
  double initial_min_distance_px = 7.0;
  int replenish_below = 1200;         // replenish when this many or fewer features remain
  int batch_max_corners = 80;         // at most this many new corners per frame
  double batch_min_distance_px = 15.0;
  double quality = 0.001;             // relative to the strongest corner of the image
  int block_size_px = 21;
  double mask_radius_px = 7.0;        // no new corner this close to a tracked feature
};

struct MotionParams {
  // Translation = mean of per-point translations weighted by 1 / (z_prev * z_cur),
  // because stereo depth uncertainty grows with z^2.
  bool depth_weighted_translation = true;
  // A point whose squared residual exceeds this multiple of the mean squared
  // residual is dropped for the second solve.
  double outlier_factor = 3.0;
  int min_points = 3;
};

struct Params {
  std::string profile = "seed";
  DetectParams detect;
  LkParams temporal;  // previous left -> current left
  LkParams stereo{5, 41, 100, 0.005, 40.0, 1e-4};  // current left -> current right
  MotionParams motion;
  double max_range_m = 9.0;  // features farther than this are shown as out of range

  static Params seed();
  // The named profile, or throws std::invalid_argument naming the known ones.
  static Params from_profile(const std::string& name);
};

}  // namespace vodom
