// Detection, stereo matching and triangulation on rendered images with exact
// depth from the renderer.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <opencv2/imgproc.hpp>
#include <opencv2/video/tracking.hpp>

#include "core/features.h"
#include "core/frame_to_frame.h"
#include "core/image.h"
#include "drivers/synthetic.h"
#include "tests/support/test_support.h"

namespace vodom {
namespace {

double percentile(std::vector<double> v, double q) {
  std::sort(v.begin(), v.end());
  return v[static_cast<std::size_t>(q * static_cast<double>(v.size() - 1))];
}

struct RenderedPair {
  std::unique_ptr<synth::SyntheticSource> source;
  Pose T_world_left;
  cv::Mat left, right;  // rectified
};

RenderedPair rendered_pair(const std::string& scenario, int frame, cv::Size size, double noise) {
  synth::SynthOptions o = test::small_options(scenario, 100, size);
  o.rig.noise_sigma = noise;
  RenderedPair pair;
  pair.source = std::make_unique<synth::SyntheticSource>(o);
  const synth::Scenario& sc = pair.source->scenario();
  pair.T_world_left = sc.T_world_left(frame / 99.0);
  cv::Mat raw_left, raw_right;
  pair.source->renderer().render(pair.T_world_left, frame, raw_left, raw_right);
  const RectificationMaps maps = make_rectification_maps(pair.source->calibration(), size);
  pair.left = rectify_left(maps, raw_left);
  pair.right = rectify_right(maps, raw_right);
  return pair;
}

TEST(StereoMatching, RecoversTrueDisparityToAFractionOfAPixel) {
  const RenderedPair pair = rendered_pair("promenade", 10, {640, 512}, 0.0);
  const StereoCalibration& c = pair.source->calibration();
  const FrameToFrameParams params;
  const auto corners = detect(pair.left, {}, 600, 10.0, params.detect);
  ASSERT_GT(corners.size(), 300u);
  const FlowResult match = match_stereo(pair.left, pair.right, corners, params.stereo);
  std::vector<double> errors, signed_errors, row_errors;
  for (std::size_t i = 0; i < corners.size(); ++i) {
    if (!match.ok[i]) continue;
    const double z = pair.source->renderer().depth_rectified(pair.T_world_left, corners[i]);
    ASSERT_TRUE(std::isfinite(z));
    const double true_disparity = c.focal_px() * c.baseline_m() / z;
    errors.push_back(std::abs((corners[i].x - match.points[i].x) - true_disparity));
    signed_errors.push_back((corners[i].x - match.points[i].x) - true_disparity);
    row_errors.push_back(std::abs(corners[i].y - match.points[i].y));
  }
  ASSERT_GT(errors.size(), corners.size() * 8 / 10);
  // Most corners lie on rich texture; a few straddle depth edges.
  std::printf("disparity error: median %.4f px, 80th %.4f px, signed median %.4f px, matched %zu of %zu\n",
              percentile(errors, 0.5), percentile(errors, 0.8), percentile(signed_errors, 0.5), errors.size(),
              corners.size());
  EXPECT_LT(percentile(errors, 0.5), 0.1);
  EXPECT_LT(percentile(errors, 0.8), 0.25);
  EXPECT_LT(std::abs(percentile(signed_errors, 0.5)), 0.05);  // no systematic offset between the cameras
  // Rectification makes rows agree: the renderer's rig has distortion and a
  // rotated right camera, so this checks the maps as well.
  EXPECT_LT(percentile(row_errors, 0.5), 0.05);
}

TEST(Triangulation, IsExactOnProjectedPoints) {
  const StereoCalibration c = calibration_from_raw(
      cv::Matx33d(700, 0, 320, 0, 700, 240, 0, 0, 1), cv::Mat::zeros(1, 5, CV_64F),
      cv::Matx33d(705, 0, 318, 0, 703, 244, 0, 0, 1), cv::Mat::zeros(1, 5, CV_64F),
      cv::Matx33d::eye(), cv::Vec3d(-0.15, 0, 0), {640, 480});
  for (const Eigen::Vector3d& p : {Eigen::Vector3d(0.3, -0.2, 2.0), Eigen::Vector3d(-1, 0.5, 7.5),
                                  Eigen::Vector3d(0, 0, 0.5)}) {
    const cv::Vec3d l = c.P_left * cv::Vec4d(p.x(), p.y(), p.z(), 1.0);
    const cv::Vec3d r = c.P_right * cv::Vec4d(p.x(), p.y(), p.z(), 1.0);
    Eigen::Vector3d q;
    // Pixels as floats, as the tracker gives them: a few micrometres of rounding.
    ASSERT_TRUE(triangulate(c.Q, cv::Point2f(static_cast<float>(l[0] / l[2]), static_cast<float>(l[1] / l[2])),
                            cv::Point2f(static_cast<float>(r[0] / r[2]), static_cast<float>(r[1] / r[2])), q));
    EXPECT_LT((q - p).norm(), 1e-5 * p.z() * p.z());
  }
  Eigen::Vector3d q;
  EXPECT_FALSE(triangulate(c.Q, {100, 100}, {100, 100}, q));  // zero disparity: at infinity
  EXPECT_FALSE(triangulate(c.Q, {100, 100}, {110, 100}, q));  // negative disparity
}

TEST(Triangulation, AgreesWithTheRenderersTrueDepth) {
  const RenderedPair pair = rendered_pair("promenade", 60, {640, 512}, 1.0);
  const FrameToFrameParams params;
  const auto corners = detect(pair.left, {}, 600, 10.0, params.detect);
  const FlowResult match = match_stereo(pair.left, pair.right, corners, params.stereo);
  std::vector<double> relative, implied_disparity;
  for (std::size_t i = 0; i < corners.size(); ++i) {
    Eigen::Vector3d p;
    if (!match.ok[i] || !triangulate(pair.source->calibration().Q, corners[i], match.points[i], p)) continue;
    const double z = pair.source->renderer().depth_rectified(pair.T_world_left, corners[i]);
    relative.push_back(std::abs(p.z() - z) / z);
    const double fb = pair.source->calibration().focal_px() * pair.source->calibration().baseline_m();
    implied_disparity.push_back(std::abs(fb / p.z() - fb / z));
  }
  ASSERT_GT(relative.size(), 200u);
  // Depth error grows with z^2 (a tenth of a pixel is 2 % at 10 m in this
  // rig), so the natural measure is the disparity the depth implies.
  EXPECT_LT(percentile(implied_disparity, 0.5), 0.15);
  EXPECT_LT(percentile(relative, 0.5), 0.03);
}

TEST(Detection, RespectsTheMaskAroundExistingFeatures) {
  const RenderedPair pair = rendered_pair("static", 0, {320, 256}, 1.0);
  const DetectParams params;
  const auto first = detect(pair.left, {}, 200, 7.0, params);
  ASSERT_GT(first.size(), 50u);
  const auto more = detect(pair.left, first, 80, 15.0, params);
  EXPECT_LE(more.size(), 80u);
  for (const auto& p : more) {
    for (const auto& q : first) EXPECT_GT(cv::norm(p - q), params.mask_radius_px - 1.0);
  }
}

TEST(Detection, FindsNothingOnABlackFrame) {
  const cv::Mat black = cv::Mat::zeros(256, 320, CV_8U);
  EXPECT_TRUE(detect(black, {}, 100, 7.0, DetectParams{}).empty());
}

}  // namespace
}  // namespace vodom

namespace vodom {
namespace {

// Gaussian noise blurred by sigma 2 (texture of 5 to 20 px), stretched to
// [low, high] grey levels, as float.
cv::Mat blurred_noise(int side, int seed, double low, double high) {
  cv::Mat noise(side, side, CV_32F);
  cv::RNG rng(seed);
  rng.fill(noise, cv::RNG::NORMAL, 0.0, 1.0);
  cv::GaussianBlur(noise, noise, cv::Size(0, 0), 2.0);
  cv::normalize(noise, noise, low, high, cv::NORM_MINMAX);
  return noise;
}

cv::Mat moved_by(const cv::Mat& image, cv::Point2f shift) {
  cv::Mat moved;
  cv::warpAffine(image, moved, cv::Matx23d(1, 0, shift.x, 0, 1, shift.y), image.size(), cv::INTER_CUBIC);
  return moved;
}

// The image under one gain and a rolling shutter's bands of mains light
// (`depth` deep, 256 rows apart: 100 Hz read out over 40 ms of a 1024-row
// sensor) at `phase`, as 8-bit grey.
cv::Mat lit(cv::Mat image, double gain, double depth, double phase) {
  for (int r = 0; r < image.rows; ++r) image.row(r) *= gain * (1.0 - depth * std::cos(2 * M_PI * r / 256.0 + phase));
  cv::Mat grey;
  image.convertTo(grey, CV_8U);
  return grey;
}

TEST(ScaledTracking, ModelsTheGrowthOfAPatch) {
  // A textured image and the same scene 12 % nearer: every patch is 12 %
  // larger. The square window of plain Lucas-Kanade is pulled off the true
  // position by the growth; the scaled patch lands on it.
  cv::Mat from;
  blurred_noise(240, 5, 20, 235).convertTo(from, CV_8U);
  cv::RNG rng(6);
  const float scale = 1.12f;
  const cv::Point2f centre(118.0f, 121.0f);
  const cv::Matx23d zoom(scale, 0, (1 - scale) * centre.x, 0, scale, (1 - scale) * centre.y);
  cv::Mat to;
  cv::warpAffine(from, to, zoom, from.size(), cv::INTER_CUBIC);

  std::vector<cv::Point2f> points, truth, starts;
  for (int i = 0; i < 60; ++i) {
    const cv::Point2f p(static_cast<float>(rng.uniform(70.0, 170.0)),
                        static_cast<float>(rng.uniform(70.0, 170.0)));
    points.push_back(p);
    truth.push_back(centre + scale * (p - centre));
    starts.push_back(truth.back() + cv::Point2f(0.6f, -0.4f));
  }
  std::vector<cv::Point2f> plain = starts;
  std::vector<unsigned char> status;
  std::vector<float> error;
  cv::calcOpticalFlowPyrLK(from, to, points, plain, status, error, cv::Size(11, 11), 0,
                           cv::TermCriteria(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, 30, 0.001),
                           cv::OPTFLOW_USE_INITIAL_FLOW);
  double plain_sq = 0, scaled_sq = 0;
  int refined = 0;
  for (std::size_t i = 0; i < points.size(); ++i) {
    cv::Point2f p = starts[i];
    if (!refine_scaled(from, to, points[i], scale, 11, 30, 0.001, p)) continue;
    ++refined;
    const cv::Point2f a = plain[i] - truth[i], b = p - truth[i];
    plain_sq += a.dot(a);
    scaled_sq += b.dot(b);
  }
  ASSERT_GE(refined, 55);
  const double plain_rms = std::sqrt(plain_sq / refined), scaled_rms = std::sqrt(scaled_sq / refined);
  std::printf("[ figures  ] 12 %% growth: square window %.3f px RMS, scaled patch %.3f px RMS\n", plain_rms,
              scaled_rms);
  EXPECT_LT(scaled_rms, 0.05);
  EXPECT_LT(scaled_rms, 0.5 * plain_rms);

  // The same scale as the square window's (no growth): the same answer.
  cv::Point2f same = points[0] + cv::Point2f(0.5f, 0.3f);
  ASSERT_TRUE(refine_scaled(from, from, points[0], 1.0f, 11, 30, 0.001, same));
  EXPECT_LT(cv::norm(same - points[0]), 0.01);
  // A patch reaching out of the image is refused and the start kept.
  cv::Point2f edge(3.0f, 50.0f);
  EXPECT_FALSE(refine_scaled(from, to, cv::Point2f(2.0f, 50.0f), scale, 11, 30, 0.001, edge));
  EXPECT_EQ(edge, cv::Point2f(3.0f, 50.0f));
}


TEST(PhotometricTracking, BandsOfLightDoNotPullTheTracks) {
  // The same view shifted by a fraction of a pixel, under a rolling
  // shutter's bands of mains light (30 % deep, never clipped) that have
  // moved on by 0.3 rad (two frames at 20 Hz) since the template was taken. Position alone is pulled by the change of
  // light; with the patch's gain and offset it lands where it does under
  // unchanged light (0.048 px RMS here: the bilinear sampling of this
  // texture).
  const cv::Mat noise = blurred_noise(256, 11, 40, 190);
  const cv::Point2f shift(0.35f, -0.25f);
  const cv::Mat moved = moved_by(noise, shift);
  const cv::Mat from = lit(noise.clone(), 1.0, 0.3, 0.2), to = lit(moved.clone(), 1.0, 0.3, 0.5);
  const cv::Mat unchanged = lit(moved.clone(), 1.0, 0.3, 0.2);
  cv::RNG rng(12);

  // Each way's RMS error over the points it refines (position alone gives
  // up on some: it wanders more than a pixel).
  struct Errors {
    double sq = 0;
    int n = 0;
    double rms() const { return std::sqrt(sq / std::max(1, n)); }
  } plain, photometric, still;
  for (int i = 0; i < 80; ++i) {
    const cv::Point2f p(static_cast<float>(rng.uniform(30.0, 226.0)), static_cast<float>(rng.uniform(30.0, 226.0)));
    const cv::Point2f truth = p + shift, start = truth + cv::Point2f(-0.3f, 0.4f);
    auto add = [&](Errors& e, const cv::Mat& image, bool with_light) {
      cv::Point2f q = start;
      if (!refine_scaled(from, image, p, 1.0f, 11, 30, 0.001, q, with_light)) return;
      e.sq += (q - truth).dot(q - truth);
      ++e.n;
    };
    add(plain, to, false);
    add(photometric, to, true);
    add(still, unchanged, false);
  }
  std::printf("[ figures  ] bands of light moved on: position alone %.3f px RMS (%d of 80 refined), with gain and "
              "offset %.3f px RMS (%d); unchanged light %.3f px RMS\n",
              plain.rms(), plain.n, photometric.rms(), photometric.n, still.rms());
  // Measured 0.39 px (67 of 80) and 0.066 px (80); unchanged 0.048 px. The
  // bound is the measured value and 20 %.
  EXPECT_EQ(photometric.n, 80);
  EXPECT_LT(photometric.rms(), 0.08);
  EXPECT_LT(photometric.rms(), 0.3 * plain.rms());

  // Unchanged light: the same answer as position alone.
  const cv::Point2f p(100.0f, 120.0f);
  cv::Point2f alone = p + cv::Point2f(0.5f, 0.3f), with_light = alone;
  ASSERT_TRUE(refine_scaled(from, unchanged, p, 1.0f, 11, 30, 0.001, alone));
  ASSERT_TRUE(refine_scaled(from, unchanged, p, 1.0f, 11, 30, 0.001, with_light, true));
  EXPECT_LT(cv::norm(alone - with_light), 0.01);
}

TEST(PhotometricTracking, TheTrackerTellsBandsFromAChangeOfExposure) {
  // Blurred noise (texture of 5 to 20 px), moved by a fraction of a pixel:
  // once under a whole stop more exposure (one gain for the image, which
  // the odometer's brightness model takes out before tracking), once under
  // a rolling shutter's bands that moved on since the template (30 % deep).
  const cv::Mat texture = blurred_noise(320, 5, 40, 160);
  const cv::Point2f shift(0.4f, -0.3f);
  const cv::Mat moved = moved_by(texture, shift);
  const cv::Mat from = lit(texture.clone(), 1.0, 0.3, 0.2);
  const cv::Mat brighter = lit(moved.clone(), 1.4, 0.0, 0.0), banded = lit(moved.clone(), 1.0, 0.3, 0.5);
  const cv::Mat unbanded = lit(texture.clone(), 1.0, 0.0, 0.0);
  std::vector<cv::Point2f> points, truth, guesses;
  for (int y = 30; y < 290; y += 20)
    for (int x = 30; x < 290; x += 20) {
      points.emplace_back(static_cast<float>(x), static_cast<float>(y));
      truth.push_back(points.back() + shift);
      guesses.push_back(truth.back() + cv::Point2f(0.3f, -0.2f));
    }
  const std::vector<unsigned char> all(points.size(), 1);
  const double exposure = light_variation(unbanded, brighter, points, truth, all, {}, 11);
  const double bands = light_variation(from, banded, points, truth, all, {}, 11);
  std::printf("[ figures  ] the light's variation across the image: %.4f under a stop more exposure, %.4f under "
              "bands that moved on\n",
              exposure, bands);
  // Measured 0.0076 and 0.096; the default profile switches to each patch's
  // own light above 0.025 (measured on rendered walks: 0.013-0.019 in clean
  // light, at a steady or flickering lamp and with visitors; 0.04-0.11 under bands).
  EXPECT_LT(exposure, 0.01);
  EXPECT_GT(bands, 0.05);

  // Tracked under the bands, from a guess a few tenths of a pixel off (the
  // prediction's): by position alone, the tracks are pulled by the change
  // of light; with each patch's own light they land where they are.
  // Judged by the 90th percentile of the kept tracks' errors (the pyramid
  // leaves the odd track far off, whichever way it is refined).
  LkParams lk{.max_level = 2, .window_px = 11, .max_iterations = 10, .epsilon_px = 0.01, .max_error = std::nullopt};
  auto error_p90 = [&](const LkParams& params, int& kept) {
    Pyramid a, b;
    build_pyramid(from, params, a);
    build_pyramid(banded, params, b);
    const FlowResult flow = track_checked(a, b, points, guesses, params, 0.6, cv::Mat(banded.size(), CV_8U, 255));
    std::vector<double> errors;
    for (std::size_t i = 0; i < points.size(); ++i) {
      if (flow.ok[i]) errors.push_back(cv::norm(flow.points[i] - truth[i]));
    }
    kept = static_cast<int>(errors.size());
    return errors.empty() ? 1e9 : percentile(errors, 0.9);
  };
  int kept_alone = 0, kept_lit = 0;
  const double alone = error_p90(lk, kept_alone);
  lk.light_variation = 0.025;
  const double with_light = error_p90(lk, kept_lit);
  std::printf("[ figures  ] tracked under bands, 90th percentile of the error: by position alone %.3f px (%d of %zu "
              "kept), with each patch's light %.3f px (%d kept)\n",
              alone, kept_alone, points.size(), with_light, kept_lit);
  EXPECT_LT(with_light, 0.15);
  EXPECT_LT(with_light, 0.3 * alone);
  // The round trip (by position alone) rejects the tracks the light pulled
  // most, and the light model those the pyramid left more than a pixel
  // off: measured 0.12 px of 104 kept, against 1.09 px of 164 (63 %; the
  // bound 60 %).
  EXPECT_GE(10 * kept_lit, 6 * kept_alone);
}

}  // namespace
}  // namespace vodom
