// Recognising a place seen before (docs/architecture.md, "Relocalization"):
// binary descriptors of a keyframe's features and of the current view,
// matched, and the current camera placed against the keyframe's stereo
// points by PnP RANSAC. What this gives is a first guess; the keyframe
// method refines it by tracking the keyframe's own features from it.
#pragma once

#include <Eigen/Core>
#include <opencv2/core.hpp>
#include <utility>
#include <vector>

#include "core/params.h"
#include "core/stereo_motion.h"
#include "core/types.h"

namespace vodom {

// Points of one image with upright ORB descriptors (rows of 32 bytes). For
// a keyframe, `index` says which of the points given each row describes
// (points too near the border get none).
struct PlaceFeatures {
  std::vector<cv::Point2f> pixels;
  std::vector<int> index;
  cv::Mat descriptors;
  bool empty() const { return pixels.empty(); }
};

// Descriptors at `points` of `image` (a keyframe's features), at full
// resolution. Upright: the rig does not roll between visits, and an
// orientation estimated per corner only adds noise to the match.
PlaceFeatures describe_points(const cv::Mat& image, const std::vector<cv::Point2f>& points);

// Corners of `image` with their descriptors, over a few pyramid levels, so
// that a place seen before from farther away is still recognised nearer.
// `fast_threshold` in grey levels.
PlaceFeatures detect_and_describe(const cv::Mat& image, const RelocalizationParams& params, int fast_threshold);

struct PlaceMatch {
  bool found = false;
  Pose T_kf_cur = Pose::Identity();  // the current camera in the keyframe's frame
  int matches = 0;                   // descriptor matches, one per corner of the current view
  int inliers = 0;                   // of those, consistent with T_kf_cur
  double rms_px = 0;                 // their reprojection error
  // Every match: (row of the keyframe's descriptors, of the current view's),
  // and whether the PnP consensus holds it.
  std::vector<std::pair<int, int>> pairs;
  std::vector<unsigned char> inlier;
};

// The current view `current` against a keyframe's descriptors (rows), whose
// points in the keyframe's camera frame are `points` (one per row). Found
// when the PnP consensus holds at least params.min_inliers matches and
// params.min_inlier_ratio of them.
PlaceMatch match_place(const cv::Mat& keyframe, const std::vector<Eigen::Vector3f>& points,
                       const PlaceFeatures& current, const RectifiedRig& rig, const RelocalizationParams& params);

}  // namespace vodom
