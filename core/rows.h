// How well the two cameras' rectified rows agree. A stereo match of a
// rectified pair lies on the same row in both images; where the cameras
// have moved against each other since the calibration (a knock, heat, a
// loose mount) it does not: a turn about the baseline shifts the right
// image up or down, a turn about the optical axis tilts it, a change of
// focal length scales it. Lucas-Kanade's stereo refinement finds each
// match's row in the right image, so the offsets r.y - l.y of the matches
// measure that, while the rig works. (A turn about the vertical, which
// shifts the matches along the rows and so biases every depth, does not
// show here; it goes with the others where a rig was knocked.)
#pragma once

#include <opencv2/core.hpp>
#include <optional>
#include <vector>

namespace vodom {

struct RowSample {
  float x = 0, y = 0;  // the left image's point, rectified pixels
  float dy = 0;        // the right match's row minus the left one's
};

struct RowAgreement {
  int matches = 0;        // the samples the fit kept
  double offset_px = 0;   // the right image's rows below the left's, at the image centre
  double per_px_x = 0;    // its change per pixel to the right (a turn about the optical axis)
  double per_px_y = 0;    // and per pixel down (a difference of scale)
  double worst_px = 0;    // the largest |offset| the fit gives at the image's four corners
  double spread_px = 0;   // the samples' robust deviation from the fit (the matching's own noise)
};

// A plane dy = offset + per_px_x * (x - cx) + per_px_y * (y - cy) fitted to
// the samples by least squares, twice more without those beyond three robust
// deviations (at least 0.05 px); nullopt below min_samples, or where the
// samples do not spread across the image (fewer than a tenth of them on
// each side of its centre, either way).
std::optional<RowAgreement> fit_row_agreement(const std::vector<RowSample>& samples, cv::Size size, double cx,
                                              double cy, int min_samples = 100);

// Beyond this offset at any of the image's corners the calibration no longer
// fits the rig: half the row tolerance of a stereo match (CheckParams::row_px,
// 1 px), so that near the corners matches begin to fail it as their own
// noise adds. A freshly calibrated rig's rows agree to about a tenth of a
// pixel (the calibration's reprojection error). Once beyond, they are said
// to agree again only below kRowsAgainPx, so that a rig near the limit is
// not told one thing and the other from keyframe to keyframe.
constexpr double kRowsAgreePx = 0.5;
constexpr double kRowsAgainPx = 0.4;
// Whether the rows disagree, given whether they did at the measure before.
inline bool rows_disagree(const RowAgreement& r, bool disagreed_before = false) {
  return r.worst_px > (disagreed_before ? kRowsAgainPx : kRowsAgreePx);
}

// The newest measure, and whether the rows disagree, judged measure after
// measure as rows_disagree does (vodomd's health and log, `vodom run`).
struct RowsJudgement {
  std::optional<RowAgreement> rows;
  bool disagree = false;
  // Takes a newer measure; true where the judgement changed with it.
  bool take(const RowAgreement& r) {
    const bool was = disagree;
    rows = r;
    disagree = rows_disagree(r, was);
    return disagree != was;
  }
};

}  // namespace vodom
