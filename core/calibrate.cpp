// Chessboard calibration with OpenCV's calibrateCamera / stereoCalibrate.
#include "core/calibrate.h"

#include <algorithm>
#include <cmath>
#include <iomanip>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>
#include <sstream>

#include "core/image.h"

namespace vodom {

std::optional<std::vector<cv::Point2f>> find_chessboard(const cv::Mat& image, cv::Size inner) {
  const cv::Mat grey = to_grey8(image);
  if (grey.empty()) return std::nullopt;
  std::vector<cv::Point2f> corners;
  const int flags = cv::CALIB_CB_ADAPTIVE_THRESH | cv::CALIB_CB_NORMALIZE_IMAGE;
  if (!cv::findChessboardCorners(grey, inner, corners, flags)) return std::nullopt;
  // The refinement window must stay inside one square, or corners slide onto
  // their neighbours: at most 40 % of the smallest corner spacing.
  double spacing = 1e9;
  for (int r = 0; r < inner.height; ++r) {
    for (int c = 0; c + 1 < inner.width; ++c) {
      const int i = r * inner.width + c;
      spacing = std::min(spacing, static_cast<double>(cv::norm(corners[i + 1] - corners[i])));
    }
  }
  for (int i = 0; i + inner.width < static_cast<int>(corners.size()); ++i) {
    spacing = std::min(spacing, static_cast<double>(cv::norm(corners[i + inner.width] - corners[i])));
  }
  const int half = std::clamp(static_cast<int>(0.4 * spacing), 2, 11);
  cv::cornerSubPix(grey, corners, cv::Size(half, half), cv::Size(-1, -1),
                   cv::TermCriteria(cv::TermCriteria::EPS | cv::TermCriteria::COUNT, 100, 1e-4));
  return corners;
}

namespace {

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v.empty() ? 0.0 : v[v.size() / 2];
}

struct Mono {
  cv::Mat K, D;
  std::vector<double> view_rms;
  double rms = 0;
};

Mono calibrate_one(const std::vector<std::vector<cv::Point3f>>& object,
                   const std::vector<std::vector<cv::Point2f>>& image, cv::Size size) {
  Mono m;
  std::vector<cv::Mat> rvecs, tvecs;
  cv::Mat std_intrinsics, std_extrinsics, per_view;
  m.D = cv::Mat::zeros(1, 5, CV_64F);
  m.rms = cv::calibrateCamera(object, image, size, m.K, m.D, rvecs, tvecs, std_intrinsics, std_extrinsics,
                              per_view);
  m.view_rms.assign(per_view.begin<double>(), per_view.end<double>());
  return m;
}

}  // namespace

CalibrateResult calibrate_stereo(const std::vector<ChessboardView>& views_in, cv::Size image_size,
                                 const CalibrateParams& params) {
  CalibrateResult result;
  std::vector<cv::Point3f> board;
  for (int r = 0; r < params.inner.height; ++r)
    for (int c = 0; c < params.inner.width; ++c)
      board.emplace_back(static_cast<float>(c * params.square_m), static_cast<float>(r * params.square_m),
                         0.0f);

  // The detector may start a symmetric board from either end; both cameras
  // must agree on the corner order or the stereo solve is meaningless.
  std::vector<ChessboardView> views = views_in;
  std::vector<int> used;
  for (std::size_t i = 0; i < views.size(); ++i) {
    result.views.push_back({views[i].name, 0, 0, false});
    if (views[i].left.size() != board.size() || views[i].right.size() != board.size()) continue;
    const cv::Point2f dir_left = views[i].left.back() - views[i].left.front();
    const cv::Point2f dir_right = views[i].right.back() - views[i].right.front();
    if (dir_left.dot(dir_right) < 0) std::reverse(views[i].right.begin(), views[i].right.end());
    used.push_back(static_cast<int>(i));
  }
  auto too_few = [&](const std::string& when) {
    result.error = "too few usable views " + when + ": " + std::to_string(used.size()) + " (need at least " +
                   std::to_string(params.min_views) + "; show the board to both cameras from more poses)";
    return result;
  };
  if (static_cast<int>(used.size()) < params.min_views) return too_few("with the board seen by both cameras");

  // Object points and the corners of both cameras for the views in `used`.
  std::vector<std::vector<cv::Point3f>> object;
  std::vector<std::vector<cv::Point2f>> img_l, img_r;
  auto select_used = [&] {
    object.assign(used.size(), board);
    img_l.clear();
    img_r.clear();
    for (int i : used) {
      img_l.push_back(views[static_cast<std::size_t>(i)].left);
      img_r.push_back(views[static_cast<std::size_t>(i)].right);
    }
  };
  Mono left, right;
  for (int round = 0; round < 2; ++round) {
    select_used();
    left = calibrate_one(object, img_l, image_size);
    right = calibrate_one(object, img_r, image_size);
    for (std::size_t k = 0; k < used.size(); ++k) {
      ViewError& v = result.views[static_cast<std::size_t>(used[k])];
      v.left_px = left.view_rms[k];
      v.right_px = right.view_rms[k];
    }
    if (round == 1) break;
    // Exclude views far worse than the rest (a blurred or misdetected board).
    std::vector<double> worst;
    for (std::size_t k = 0; k < used.size(); ++k)
      worst.push_back(std::max(left.view_rms[k], right.view_rms[k]));
    const double limit = std::max(params.min_exclusion_px, params.exclusion_factor * median(worst));
    std::vector<int> kept;
    for (std::size_t k = 0; k < used.size(); ++k) {
      if (worst[k] > limit) {
        ViewError& v = result.views[static_cast<std::size_t>(used[k])];
        v.excluded = true;
        std::ostringstream text;
        text << std::fixed << std::setprecision(2) << "view " << v.name << " excluded: reprojection error "
             << worst[k] << " px (limit " << limit << " px)";
        result.messages.push_back(text.str());
      } else {
        kept.push_back(used[k]);
      }
    }
    if (kept.size() == used.size()) break;
    used = kept;
    if (static_cast<int>(used.size()) < params.min_views) return too_few("after excluding bad views");
  }

  select_used();
  cv::Mat R, T, E, F;
  result.rms_px =
      cv::stereoCalibrate(object, img_l, img_r, left.K, left.D, right.K, right.D, image_size, R, T, E, F,
                          cv::CALIB_USE_INTRINSIC_GUESS,
                          cv::TermCriteria(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, 200, 1e-9));
  if (!std::isfinite(result.rms_px) || !cv::checkRange(R) || !cv::checkRange(T)) {
    result.error = "stereo calibration did not converge";
    return result;
  }
  result.calibration = calibration_from_raw(cv::Matx33d(left.K), left.D, cv::Matx33d(right.K), right.D,
                                            cv::Matx33d(R), cv::Vec3d(T), image_size);
  result.calibration.rms_px = result.rms_px;
  result.used_views = static_cast<int>(used.size());

  // Row agreement after rectification.
  double sum = 0;
  std::size_t n = 0;
  const StereoCalibration& c = result.calibration;
  for (std::size_t k = 0; k < img_l.size(); ++k) {
    std::vector<cv::Point2f> rl, rr;
    cv::undistortPoints(img_l[k], rl, cv::Mat(c.K_left), c.dist_left, cv::Mat(c.R_left), cv::Mat(c.P_left));
    cv::undistortPoints(img_r[k], rr, cv::Mat(c.K_right), c.dist_right, cv::Mat(c.R_right),
                        cv::Mat(c.P_right));
    for (std::size_t j = 0; j < rl.size(); ++j, ++n) sum += std::abs(rl[j].y - rr[j].y);
  }
  result.rectified_row_error_px = n ? sum / static_cast<double>(n) : 0.0;
  result.ok = true;
  return result;
}

}  // namespace vodom
