// Plane and sphere fits, sphere centres from a rendered stereo pair, and the
// odometer-to-scanner alignment recovered from rendered spheres and a
// synthetic scanner cloud.
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <random>

#include "core/geometry_fit.h"
#include "core/image.h"
#include "core/metrics.h"
#include "core/precision.h"
#include "drivers/synthetic.h"
#include "tests/support/test_support.h"

namespace vodom {
namespace {

const std::vector<Eigen::Vector3d>& kCentres = test::sphere_targets();
constexpr double kRadius = test::kSphereRadius;

std::vector<Eigen::Vector3d> scanner_cloud(const std::vector<Eigen::Vector3d>& centres, double noise, std::uint32_t seed) {
  return test::scanner_cloud(centres, test::kSphereRadius, noise, seed);
}

TEST(PlaneFit, RecoversPlaneAndDistances) {
  std::vector<Eigen::Vector3d> pts;
  const Eigen::Vector3d n = Eigen::Vector3d(0.1, -0.2, 1).normalized();
  std::mt19937 rng(1);
  std::uniform_real_distribution<double> u(-1, 1);
  const Eigen::Vector3d a = n.unitOrthogonal(), b = n.cross(a);
  for (int i = 0; i < 100; ++i) {
    const Eigen::Vector3d q = Eigen::Vector3d(0, 0, 3) + u(rng) * a + u(rng) * b;
    pts.push_back(q + 0.01 * n);
    pts.push_back(q - 0.01 * n);
  }
  const auto fit = fit_plane(pts);
  ASSERT_TRUE(fit.has_value());
  EXPECT_GT(std::abs(fit->normal.dot(n)), 1 - 1e-9);
  EXPECT_NEAR(fit->std_m, 0.01, 1e-6);
  EXPECT_FALSE(fit_plane({{0, 0, 1}, {1, 1, 1}, {2, 2, 1}}).has_value());
}

TEST(SphereFit, FindsEverySphereInANoisyCloud) {
  const auto cloud = scanner_cloud(kCentres, 0.001, 2);
  const auto spheres = find_spheres(cloud, kRadius, 0.003, 200, 10);
  ASSERT_EQ(spheres.size(), kCentres.size());
  for (const auto& c : kCentres) {
    double nearest = 1e9;
    for (const auto& s : spheres) nearest = std::min(nearest, (s.centre - c).norm());
    EXPECT_LT(nearest, 0.0005);
  }
  const auto near = fit_sphere_near(cloud, kCentres[0] + Eigen::Vector3d(0.02, -0.01, 0.01), kRadius, 0.003);
  ASSERT_TRUE(near.has_value());
  EXPECT_LT((near->centre - kCentres[0]).norm(), 0.0005);
}

TEST(Alignment, FindsTheCorrespondenceAndRefusesTooFew) {
  const Pose T = test::make_pose({0.2, -0.5, 0.1}, {0.3, -0.1, 0.8});
  std::vector<Eigen::Vector3d> to;
  for (const auto& c : kCentres) to.push_back(T * c);
  std::vector<Eigen::Vector3d> shuffled = to;
  std::swap(shuffled[0], shuffled[3]);
  std::swap(shuffled[1], shuffled[5]);
  const Alignment a = align_point_sets(kCentres, shuffled);
  ASSERT_TRUE(a.ok) << a.error;
  EXPECT_LT((a.T_to_from.matrix() - T.matrix()).cwiseAbs().maxCoeff(), 1e-9);
  EXPECT_EQ(a.match[0], 3);
  EXPECT_EQ(a.match[1], 5);
  const Alignment two = align_point_sets({kCentres[0], kCentres[1]}, {to[0], to[1]});
  EXPECT_FALSE(two.ok);
  EXPECT_NE(two.error.find("at least 3 spheres"), std::string::npos) << two.error;
  // A square is symmetric: no unique answer without order.
  const std::vector<Eigen::Vector3d> square = {{0, 0, 1}, {1, 0, 1}, {1, 1, 1}, {0, 1, 1}};
  EXPECT_FALSE(align_point_sets(square, square).ok);
  EXPECT_TRUE(align_point_sets(square, square, true).ok);
}

TEST(Alignment, RecoversTheScannerTransformFromRenderedSpheresAndACloud) {
  synth::RigOptions rig;  // full 1280x1024: the precision the alignment is made at
  rig.noise_sigma = 1.0;
  const synth::Renderer renderer(synth::make_scenario("static").scene, rig, 5);
  const StereoCalibration& c = renderer.calibration();
  // Render in the raw left frame; the odometer frame is the rectified one.
  std::vector<Eigen::Vector3d> raw;
  for (const auto& p : kCentres) raw.push_back(renderer.T_left_rect() * p);
  cv::Mat left, right;
  renderer.render_spheres(raw, kRadius, 9, left, right);
  const RectificationMaps maps = make_rectification_maps(c, left.size());
  const auto odometer_side = stereo_sphere_centres(rectify_left(maps, left), rectify_right(maps, right), c, 200);
  ASSERT_EQ(odometer_side.size(), kCentres.size());
  for (const auto& p : odometer_side) {
    double nearest = 1e9;
    for (const auto& q : kCentres) nearest = std::min(nearest, (p - q).norm());
    EXPECT_LT(nearest, 0.003) << p.transpose();
  }

  // The scanner sees the same spheres from its own frame.
  const Pose T_scanner_odometer = test::make_pose({0.05, 3.0, -0.02}, {0.12, -0.35, 0.2});
  std::vector<Eigen::Vector3d> centres_scanner;
  for (const auto& p : kCentres) centres_scanner.push_back(T_scanner_odometer * p);
  std::vector<Eigen::Vector3d> found;
  for (const auto& s : find_spheres(scanner_cloud(centres_scanner, 0.001, 4), kRadius, 0.003, 200, 10)) {
    found.push_back(s.centre);
  }
  ASSERT_EQ(found.size(), kCentres.size());
  const Alignment a = align_point_sets(found, odometer_side);  // Tvl: scanner -> odometer
  ASSERT_TRUE(a.ok) << a.error;
  const Pose truth = T_scanner_odometer.inverse();
  const double t_err = (a.T_to_from.translation() - truth.translation()).norm();
  const double r_err = rotation_angle_deg(a.T_to_from.linear().transpose() * truth.linear());
  std::printf("alignment: %.3f mm, %.4f deg off; residual RMS %.3f mm\n", 1e3 * t_err, r_err, 1e3 * a.rms_m);
  EXPECT_LT(t_err, 0.001);
  EXPECT_LT(r_err, 0.05);
  // The residual reflects the stereo noise, not a wrong fit.
  EXPECT_LT(a.rms_m, 0.003);
}

}  // namespace
}  // namespace vodom

namespace vodom {
namespace {

TEST(Precision, PanelSpreadGrowsWithDepthSquared) {
  synth::RigOptions rig;
  rig.size = {640, 512};
  rig.noise_sigma = 2.0;
  std::vector<std::pair<double, double>> samples;
  for (double z : {1.5, 2.25, 3.0, 3.75, 4.5}) {
    // Same image at every distance: what changes is the geometry, sigma_z = z^2 sigma_d / (f b).
    const synth::Renderer renderer(test::panel_scene(z), rig, 3);
    cv::Mat left, right;
    renderer.render(Pose::Identity(), 0, left, right);
    const RectificationMaps maps = make_rectification_maps(renderer.calibration(), left.size());
    const auto p = panel_precision(rectify_left(maps, left), rectify_right(maps, right), renderer.calibration(),
                                   cv::Rect(192, 154, 256, 204));
    ASSERT_TRUE(p.has_value()) << z;
    EXPECT_GT(p->points, 100);
    EXPECT_NEAR(p->mean_depth_m, z, 0.02 * z);
    samples.emplace_back(p->mean_depth_m, p->std_m);
  }
  const double a = fit_depth_squared(samples);
  for (const auto& [z, s] : samples) {
    std::printf("panel at %.2f m: sigma %.3f mm, model %.3f mm\n", z, 1e3 * s, 1e3 * a * z * z);
    EXPECT_NEAR(s / (a * z * z), 1.0, 0.2) << "at " << z << " m";
  }
}

}  // namespace
}  // namespace vodom
