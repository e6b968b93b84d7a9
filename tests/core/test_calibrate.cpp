// Stereo chessboard calibration on rendered views with known intrinsics,
// distortion and baseline, and on OpenCV's real chessboard pairs.
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <filesystem>
#include <opencv2/imgcodecs.hpp>
#include <random>

#include "core/calibrate.h"
#include "drivers/synthetic.h"
#include "tests/support/test_support.h"

namespace vodom {
namespace {

std::vector<ChessboardView> rendered_views(const synth::Renderer& renderer, cv::Size inner, double square, int count,
                                           std::uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(-1, 1);
  std::vector<ChessboardView> views;
  const double w = (inner.width - 1) * square, h = (inner.height - 1) * square;
  for (int i = 0; i < count; ++i) {
    const double z = 0.9 + 0.4 * (u(rng) + 1);
    // Board centre placed across the field of view; tilted up to ~35 deg.
    const Eigen::Vector3d centre(0.35 * z * u(rng), 0.25 * z * u(rng), z);
    const Eigen::Matrix3d R = (Eigen::AngleAxisd(0.6 * u(rng), Eigen::Vector3d::UnitY()) *
                               Eigen::AngleAxisd(0.6 * u(rng), Eigen::Vector3d::UnitX()) *
                               Eigen::AngleAxisd(0.25 * u(rng), Eigen::Vector3d::UnitZ()))
                                  .toRotationMatrix();
    Pose T = Pose::Identity();
    T.linear() = R;
    T.translation() = centre - R * Eigen::Vector3d(w / 2, h / 2, 0);
    cv::Mat left, right;
    renderer.render_chessboard(T, inner, square, 100 + i, left, right);
    const auto l = find_chessboard(left, inner);
    const auto r = find_chessboard(right, inner);
    ChessboardView v;
    v.name = "view" + std::to_string(i);
    if (l) v.left = *l;
    if (r) v.right = *r;
    views.push_back(v);
  }
  return views;
}

TEST(Calibrate, RecoversTheRenderedRig) {
  synth::RigOptions rig;
  rig.size = {640, 512};
  rig.noise_sigma = 1.0;
  const synth::Renderer renderer(synth::make_scenario("static").scene, rig, 3);
  const cv::Size inner(9, 6);
  const auto views = rendered_views(renderer, inner, 0.05, 20, 11);
  int found = 0;
  for (const auto& v : views) found += !v.left.empty() && !v.right.empty();
  ASSERT_GE(found, 12) << "the board should be found in most rendered views";

  CalibrateParams params;
  params.inner = inner;
  params.square_m = 0.05;
  const CalibrateResult result = calibrate_stereo(views, rig.size, params);
  ASSERT_TRUE(result.ok) << result.error;
  const StereoCalibration& truth = renderer.calibration();
  const StereoCalibration& c = result.calibration;
  for (int k = 0; k < 2; ++k) {
    const cv::Matx33d& K = k ? c.K_right : c.K_left;
    const cv::Matx33d& Kt = k ? truth.K_right : truth.K_left;
    EXPECT_NEAR(K(0, 0), Kt(0, 0), 0.005 * Kt(0, 0)) << "camera " << k;
    EXPECT_NEAR(K(1, 1), Kt(1, 1), 0.005 * Kt(1, 1)) << "camera " << k;
    EXPECT_NEAR(K(0, 2), Kt(0, 2), 0.005 * Kt(0, 2)) << "camera " << k;
    EXPECT_NEAR(K(1, 2), Kt(1, 2), 0.005 * Kt(1, 2)) << "camera " << k;
  }
  ASSERT_TRUE(c.T.has_value());
  EXPECT_NEAR(cv::norm(*c.T), 0.12, 0.005 * 0.12);
  EXPECT_LT(result.rms_px, 0.3);
  EXPECT_LT(result.rectified_row_error_px, 0.1);
  std::printf("rendered rig: fx %.2f (true %.2f), baseline %.5f m, RMS %.3f px, rows %.3f px, %d views\n",
              c.K_left(0, 0), truth.K_left(0, 0), cv::norm(*c.T), result.rms_px, result.rectified_row_error_px,
              result.used_views);
}

TEST(Calibrate, ExcludesABadViewAndRefusesTooFew) {
  synth::RigOptions rig;
  rig.size = {640, 512};
  const synth::Renderer renderer(synth::make_scenario("static").scene, rig, 3);
  const cv::Size inner(9, 6);
  auto views = rendered_views(renderer, inner, 0.05, 14, 5);
  std::vector<ChessboardView> usable;
  for (const auto& v : views)
    if (!v.left.empty() && !v.right.empty()) usable.push_back(v);
  ASSERT_GE(usable.size(), 8u);
  // Corrupt one view's corners by a couple of pixels: a misdetected board.
  std::mt19937 rng(1);
  std::normal_distribution<float> g(0, 3);
  for (auto& p : usable[2].left) p += cv::Point2f(g(rng), g(rng));
  CalibrateParams params;
  params.inner = inner;
  params.square_m = 0.05;
  const CalibrateResult result = calibrate_stereo(usable, rig.size, params);
  ASSERT_TRUE(result.ok) << result.error;
  EXPECT_TRUE(result.views[2].excluded);
  ASSERT_EQ(result.messages.size(), 1u);
  EXPECT_NE(result.messages[0].find(usable[2].name), std::string::npos);
  EXPECT_LT(result.rms_px, 0.3);

  usable.resize(3);
  const CalibrateResult few = calibrate_stereo(usable, rig.size, params);
  EXPECT_FALSE(few.ok);
  EXPECT_NE(few.error.find("too few usable views"), std::string::npos) << few.error;
}

TEST(Calibrate, RealChessboardPairsFromOpenCV) {
  const std::filesystem::path dir = "/usr/share/doc/opencv-doc/examples/data";
  if (!std::filesystem::exists(dir / "left01.jpg")) GTEST_SKIP() << "opencv-doc's chessboard images are not installed";
  std::vector<ChessboardView> views;
  cv::Size size;
  for (int i = 1; i <= 14; ++i) {
    char l[32], r[32];
    std::snprintf(l, sizeof l, "left%02d.jpg", i);
    std::snprintf(r, sizeof r, "right%02d.jpg", i);
    if (!std::filesystem::exists(dir / l) || !std::filesystem::exists(dir / r)) continue;  // there is no pair 10
    const cv::Mat left = cv::imread((dir / l).string(), cv::IMREAD_GRAYSCALE);
    const cv::Mat right = cv::imread((dir / r).string(), cv::IMREAD_GRAYSCALE);
    if (left.empty() || right.empty()) continue;
    size = left.size();
    ChessboardView v;
    v.name = l;
    if (auto c = find_chessboard(left, {9, 6})) v.left = *c;
    if (auto c = find_chessboard(right, {9, 6})) v.right = *c;
    views.push_back(v);
  }
  ASSERT_GE(views.size(), 10u);
  CalibrateParams params;
  params.inner = {9, 6};
  params.square_m = 0.025;
  const CalibrateResult result = calibrate_stereo(views, size, params);
  ASSERT_TRUE(result.ok) << result.error;
  std::printf("OpenCV sample pairs: RMS %.3f px, rows %.3f px, %d views used\n", result.rms_px,
              result.rectified_row_error_px, result.used_views);
  EXPECT_LT(result.rms_px, 1.0);
  EXPECT_LT(result.rectified_row_error_px, 0.5);
}

}  // namespace
}  // namespace vodom
