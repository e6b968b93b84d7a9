// Parameters of the odometers' steps, in plain structs with named defaults.
// Each method gathers the ones it uses in a struct of its own
// (FrameToFrameParams, KeyframeParams); a profile picks a method and its
// values (core/profile.h, docs/product.md).
#pragma once

#include <optional>

namespace vodom {

// Pyramidal Lucas-Kanade settings. The defaults are the thesis' temporal
// tracking (docs/product.md, "The thesis' method").
struct LkParams {
  int max_level = 3;   // pyramid levels above the base image (OpenCV maxLevel)
  int window_px = 21;  // square search window side
  int max_iterations = 100;
  double epsilon_px = 0.001;  // stop when the update is smaller
  // Reject when the patch's minimum gradient eigenvalue (OpenCV's normalisation)
  // is below this: a flat patch carries no position information. OpenCV's default.
  double min_eigen = 1e-4;
  // Reject when OpenCV's mean absolute patch difference exceeds this (grey
  // levels); none: no such test (the keyframe method checks its tracks by
  // a round trip instead).
  std::optional<double> max_error = 30.0;
  // Where the light's change differs across the image by more than this
  // (the deviation of the tracked patches' log gains, track_checked), every
  // track is refined at full resolution with its patch's own gain and
  // offset; none: position alone, under one gain for the whole image.
  std::optional<double> light_variation = std::nullopt;
};

// Shi-Tomasi detection with the thesis' mask-and-small-batch replenishment.
struct DetectParams {
  int initial_max_corners = 1200;  // at start-up (and after a loss)
  double initial_min_distance_px = 7.0;
  int replenish_below = 1200;  // replenish when this many or fewer features remain
  int batch_max_corners = 80;  // at most this many new corners per frame
  double batch_min_distance_px = 15.0;
  double quality = 0.001;  // relative to the strongest corner of the image
  int block_size_px = 21;
  double mask_radius_px = 7.0;  // no new corner this close to a tracked feature
};

// The thesis' 3D-3D motion estimate.
struct MotionParams {
  // Translation = mean of per-point translations weighted by 1 / (z_prev * z_cur),
  // because stereo depth uncertainty grows with z^2.
  bool depth_weighted_translation = true;
  // A point whose squared residual exceeds this multiple of the mean squared
  // residual is dropped for the second solve.
  double outlier_factor = 3.0;
  int min_points = 3;
};

// Grid detection for the keyframe method: FAST candidates, the strongest one
// per empty cell. The grid is counted in cells, so the density is the same at
// every image size.
struct GridParams {
  int cells_x = 40;
  int cells_y = 32;
  int fast_threshold = 12;  // grey levels, at least ...
  double fast_noise_factor = 6.0;  // ... and at least this many times the image's noise deviation
  // Shi-Tomasi score (gradients in full scale per pixel) below which a corner
  // is flat; at least weak_noise_factor times the noise's.
  double min_eigen = 2e-4;
  int border_px = 12;       // no feature this close to the valid image border
  // When a keyframe has fewer features than weak_below, the cells without a
  // clear corner are searched at this pyramid level (0: not at all), where
  // weak texture stands out of the averaged noise ...
  int weak_below = 300;
  int weak_level = 2;
  // ... and their best point is taken when its Shi-Tomasi score is this many
  // times that of the noise there ...
  double weak_noise_factor = 4.0;
  // ... which is this many times the base image's noise variance (grey
  // levels squared over 255^2): the median over the cells of the best
  // point's score on white noise, measured at level 2 with 16-pixel cells
  // (largest 0.0194; the pyramid's smoothing correlates the noise, so no
  // simple formula gives it). Held by GridDetection.NoiseIs... in the tests.
  double weak_noise_score = 0.0096;
  // The information of a weak feature's measurements relative to a clear
  // corner's: weak texture is matched about four times less precisely
  // (RectifiedStereo.NoDisparityBias... measures a median error of 0.30 px
  // on plaster against 0.07 px on a pattern), so it weighs 1/16 in the
  // motion estimate, its uncertainty and the bundle adjustment.
  double weak_weight = 1.0 / 16.0;
  // A weak feature's smaller gradient eigenvalue is at least this share of
  // its larger one: a blotch, not the edge of a shadow or a wall.
  double weak_isotropy = 0.25;
};

// Consistency checks of the keyframe method, in pixels of the full image.
struct CheckParams {
  double forward_backward_px = 0.6;  // temporal track, then back: must land this close
  double row_px = 1.0;               // rectified rows of left and right must agree
  double left_right_px = 0.8;        // stereo match, then back: must land this close
  double min_depth_m = 0.35;         // sets the largest disparity searched
  double max_depth_m = 60.0;         // sets the smallest disparity accepted
  int search_patch_px = 9;           // zero-mean NCC patch of the disparity search
  double min_ncc = 0.7;
};

// Robust motion of the keyframe method: RANSAC over 3-point Horn hypotheses
// scored by reprojection error, then Gauss-Newton on the reprojection error
// in both images of both frames with a Huber loss.
struct RobustParams {
  int ransac_iterations = 120;
  double inlier_px = 2.0;
  // Where the matches scatter more than inlier_px assumes (motion blur
  // smears a feature by pixels along the motion, and its track scatters by
  // a pixel that way), a cut at inlier_px keeps the tracks that happen to
  // agree with a wrong motion and drops the rest: on a pan at 95 deg/s with
  // 8 ms of blur, a step came out 19.2 mm off the truth from 259 of 327
  // tracks. So once the motion is refined, where the median error of the
  // clear corners (weight 1; weak texture scatters by its own, which its
  // weight holds) within max_inlier_px is more than inlier_px /
  // inlier_median_ratio, the inliers are taken again within that many
  // times the median, at most max_inlier_px (= inlier_px: never), and
  // refined until they no longer change: that step 1.6 mm off. A sharp
  // frame's median error is a quarter to a third of inlier_px.
  // Only where the scatter is a blur's, along one direction: the clear
  // corners' errors in the image spread at least min_elongation times more
  // one way than across it (their second moments' eigenvalues: 1.5-3 on
  // the pans of `stations --fast --blur`). A sharp frame's large errors are
  // the view's own (patches turned or foreshortened at the end of a half
  // turn; 1.06-1.32 on `revisit`), and widened there the poses came out
  // worse (`revisit`'s stations 0.4 mm, `loop3`'s ATE 0.5 mm).
  double inlier_median_ratio = 2.5;
  double max_inlier_px = 4.0;
  double min_elongation = 1.4;
  // The same with the threshold never widened: a confirmation's, strict.
  RobustParams at_inlier_px() const {
    RobustParams p = *this;
    p.max_inlier_px = p.inlier_px;
    return p;
  }
  double huber_px = 1.0;
  int refine_iterations = 10;
  int min_inliers = 40;            // fewer: lost
  double min_inlier_ratio = 0.25;  // of the tracked features; fewer: lost
  // Estimated 1-sigma of the translation over the inliers' median depth;
  // larger: lost (0.0045 = 13.5 mm in a room 3 m deep, 9 cm at 20 m). The
  // 1-sigma counts each correspondence once with the noise of both its
  // observations (stereo_motion.cpp), twice what the normal equations alone
  // say. Between the bare wall, where views of a few dozen features in a
  // corner must be lost (Accuracy.Textureless...: steps 12-14 mm off at
  // 0.006), and plaster at 0.6 m, whose weak features must not be
  // (Accuracy.Plaster...: a frame lost at 0.003).
  double max_sigma_depth_ratio = 0.0045;
  double pixel_sigma = 0.25;  // assumed matching noise, for the loss limit (max_sigma_depth_ratio)
  // The reported covariance uses the noise the residuals show, but never
  // less than this (pixel locking and interpolation leave that much).
  double min_pixel_sigma = 0.02;
};

// When the keyframe method takes a new keyframe.
struct KeyframeSelection {
  double min_tracked_ratio = 0.6;      // keep the keyframe while this share of its features is an inlier
  int min_tracked = 150;               // ... and at least this many
  // The rig stands still where this many steps in a row (from one frame to
  // the next) are each within still_sigmas of the estimate's 1-sigma, in
  // position and in rotation: not a start or a stop, still moving a little.
  int still_frames = 3;
  double still_sigmas = 2.0;
  double max_rotation_deg = 10.0;      // or until the view turned this far
  double max_translation_ratio = 0.2;  // or moved this share of the median scene depth
};

// The covariance the keyframe method reports: the noise of its estimates,
// carried along the keyframe chain, plus what no single estimate shows —
// the slow drift of calibration error and residual stereo bias — modelled as
// a 1-sigma growing with the path: this share of the distance travelled
// (isotropic in position) and of the angle turned (in rotation).
struct UncertaintyParams {
  double drift_per_metre = 0.0005;
  double drift_per_radian = 0.001;
};

// The keyframe method's windowed bundle adjustment, at every new keyframe.
struct WindowParams {
  bool enabled = true;
  int keyframes = 5;  // the window, the oldest held fixed (at least 2)
  int iterations = 4;
};

// Relocalization of the keyframe method after a loss (docs/architecture.md,
// "Relocalization"): the last keyframes are kept with their images, and a
// view after a loss is recognised against them.
struct RelocalizationParams {
  bool enabled = true;
  int keyframes = 16;           // the newest kept with their two rectified images (for relocalization)
  // Every keyframe is kept in the map, compactly (its pose and, of up to
  // `place_features` of its features, descriptors, stereo observations and
  // patches: about 47 kB), up to this many, the oldest giving way: a day's
  // 5 000 in some 230 MB.
  int map_keyframes = 5000;
  // A keyframe where the map already holds its place is merged into it
  // when it gives up its images: recognised (a loop closed within
  // LoopParams::every keyframes of it), and seen from a kept keyframe of
  // before within half the motion that makes a new keyframe
  // (KeyframeSelection: a tenth of that one's median depth, 5 deg), which
  // holds as many place features or half as many at least. A walk that goes
  // round the same rooms then keeps them once.
  bool merge_places = true;
  int place_features = 300;
  int features = 1000;          // corners of the current view described
  int levels = 4;               // of the current view's pyramid (a place seen nearer again)
  double level_scale = 1.25;
  double ratio = 0.8;           // a match's distance against the second best's
  int max_distance = 64;        // Hamming, of 256 bits
  double pnp_px = 2.0;          // PnP RANSAC's inlier limit
  int pnp_iterations = 300;
  int min_inliers = 30;         // of the PnP consensus
  double min_inlier_ratio = 0.3;
  int candidates_per_frame = 2;  // keyframes tried on one frame
  int retry_every = 4;           // frames, while a segment started after a loss is not joined
  // The tracking that confirms a place: as well measured as any tracked
  // frame (RobustParams' limits), with at least this many inliers, and
  // within this of the descriptors' own estimate (PnP), which it does not
  // depend on.
  int confirm_inliers = 40;
  double confirm_m = 0.05;
  double confirm_deg = 1.0;
  // Of the kept keyframe's features that the confirmed pose puts in view
  // in both images at near the scale they were kept at (within 11 %), the
  // share its tracking must hold as inliers, when there are at least 20 of
  // them: where a print of the same painting, or a pillar like the others,
  // matches but the wall around it does not, the place is another one
  // (on `twins` 27 to 53 % held; the true places of `blackout` and of a
  // gap in `line`, 93 to 100 %).
  double tracked_share = 0.7;
  double share_scale = 1.11;
  int share_min_features = 20;
  // How far the rig can have gone while the odometer was blind: a place
  // farther from the held pose than this speed times the time without
  // tracking (plus the slack) is not where the rig is, however well it
  // matches (a painting that hangs twice, a row of pillars).
  double max_speed_mps = 2.0;
  double max_turn_dps = 180.0;
  double slack_m = 0.3;
  double slack_deg = 20.0;
};

// Loop closure of the keyframe method (docs/architecture.md, "Loop
// closure"): each new keyframe against the kept ones of its segment that it
// has walked away from and come back to.
struct LoopParams {
  bool enabled = true;
  // Walked since the kept keyframe (along the keyframes' parents): turning
  // on the spot is no loop (panning back and forth over a view at 120 deg/s
  // with motion blur, a closure only added its own error).
  double min_path_m = 1.0;
  // Where the kept keyframe can be, given the drift: within this share of
  // the path walked since, plus a radius, and looking the same way.
  double drift_share = 0.05;
  double radius_m = 0.3;
  double view_deg = 30.0;
  double drift_deg_per_m = 0.5;  // the rotation the correction may have
  double slack_deg = 3.0;
  int candidates = 2;  // tried per keyframe, nearest first
  int every = 5;       // keyframes from one closure to the next
  // Of the kept features in view, the share the closure's tracking must
  // hold as inliers.
  double tracked_share = 0.5;
  // The closure's own measurement, tracked from the kept patches, holds as
  // many inliers as a relocalization's confirmation and agrees with PnP as
  // it does (RelocalizationParams: confirm_inliers, confirm_m, confirm_deg).
  // The pose graph's odometry edges: each keyframe's motion from the one it
  // was measured from, its uncertainty widened by the drift model
  // (UncertaintyParams) and at least this.
  double floor_m = 0.0005;
  double floor_deg = 0.02;
  int iterations = 10;
};

}  // namespace vodom
