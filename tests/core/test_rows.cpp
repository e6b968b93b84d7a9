// How the cameras' rows agree: the fit of the stereo matches' row offsets.
#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "core/rows.h"

namespace vodom {
namespace {

constexpr double kCx = 319.5, kCy = 255.5;
const cv::Size kSize(640, 512);

std::vector<RowSample> plane_samples(double offset, double per_x, double per_y, double noise, double outliers,
                                     int n = 600) {
  std::mt19937 rng(5);
  std::uniform_real_distribution<float> x(0, 639), y(0, 511), u(0, 1);
  std::normal_distribution<double> e(0, noise > 0 ? noise : 1.0);
  std::vector<RowSample> samples;
  for (int i = 0; i < n; ++i) {
    RowSample s{x(rng), y(rng), 0};
    s.dy = static_cast<float>(offset + per_x * (s.x - kCx) + per_y * (s.y - kCy) + (noise > 0 ? e(rng) : 0.0));
    // A mismatch within the stereo check's 1 px, either way.
    if (u(rng) < outliers) s.dy = u(rng) < 0.5f ? 0.9f : -0.9f;
    samples.push_back(s);
  }
  return samples;
}

TEST(RowAgreement, AnOffsetATiltAndAScaleAreFoundThroughMismatches) {
  // A right camera 0.3 px low, turned about its axis by 0.06 degrees and 0.05 % larger.
  const std::optional<RowAgreement> r = fit_row_agreement(plane_samples(0.3, 0.001, 0.0005, 0.05, 0.1), kSize, kCx, kCy);
  ASSERT_TRUE(r);
  EXPECT_NEAR(r->offset_px, 0.3, 0.01);
  EXPECT_NEAR(r->per_px_x, 0.001, 3e-5);
  EXPECT_NEAR(r->per_px_y, 0.0005, 3e-5);
  // The largest at a corner: 0.3 + 0.001 * 319.5 + 0.0005 * 255.5.
  EXPECT_NEAR(r->worst_px, 0.3 + 0.3195 + 0.12775, 0.02);
  EXPECT_NEAR(r->spread_px, 0.05, 0.01);
  EXPECT_GT(r->matches, 500);  // the mismatches left out
  EXPECT_LT(r->matches, 560);
  EXPECT_TRUE(rows_disagree(*r));
}

TEST(RowAgreement, ARigNearTheLimitIsNotToldOneThingAndTheOther) {
  RowAgreement r;
  r.worst_px = 0.45;
  EXPECT_FALSE(rows_disagree(r));
  EXPECT_TRUE(rows_disagree(r, true)) << "once beyond 0.5 px, until below 0.4";
  r.worst_px = 0.55;
  EXPECT_TRUE(rows_disagree(r));
  r.worst_px = 0.39;
  EXPECT_FALSE(rows_disagree(r, true));
  // Measure after measure: a change of judgement is told once.
  RowsJudgement judged;
  std::vector<bool> changed;
  for (const double worst : {0.3, 0.55, 0.45, 0.52, 0.41, 0.38, 0.45}) {
    r.worst_px = worst;
    changed.push_back(judged.take(r));
  }
  EXPECT_EQ(changed, (std::vector<bool>{false, true, false, false, false, true, false}));
  EXPECT_FALSE(judged.disagree);
  EXPECT_EQ(judged.rows->worst_px, 0.45);
}

TEST(RowAgreement, AgreeingRowsAreNoProblem) {
  const std::optional<RowAgreement> r = fit_row_agreement(plane_samples(0.0, 0.0, 0.0, 0.05, 0.1), kSize, kCx, kCy);
  ASSERT_TRUE(r);
  EXPECT_LT(r->worst_px, 0.03);
  EXPECT_FALSE(rows_disagree(*r));
}

TEST(RowAgreement, TooFewOrOneSidedSamplesTellNothing) {
  EXPECT_FALSE(fit_row_agreement(plane_samples(0.3, 0, 0, 0.05, 0, 99), kSize, kCx, kCy));
  EXPECT_TRUE(fit_row_agreement(plane_samples(0.3, 0, 0, 0.0, 0, 100), kSize, kCx, kCy));
  // Enough before the mismatches are left out, too few after.
  EXPECT_FALSE(fit_row_agreement(plane_samples(0.3, 0, 0, 0.0, 0.2, 110), kSize, kCx, kCy));
  // All in the left half: a tilt across the image cannot be told.
  std::vector<RowSample> left = plane_samples(0.3, 0.001, 0, 0.05, 0);
  for (RowSample& s : left) s.x = 0.49f * s.x;
  EXPECT_FALSE(fit_row_agreement(left, kSize, kCx, kCy));
  std::vector<RowSample> top = plane_samples(0.3, 0, 0.001, 0.05, 0);
  for (RowSample& s : top) s.y = 0.49f * s.y;
  EXPECT_FALSE(fit_row_agreement(top, kSize, kCx, kCy));
}

}  // namespace
}  // namespace vodom
