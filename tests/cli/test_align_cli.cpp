// `vodom align` and `vodom precision` as a user runs them, on rendered images
// and a synthetic scan written to files.
#include <gtest/gtest.h>

#include <sstream>

#include <filesystem>
#include <fstream>
#include <opencv2/imgcodecs.hpp>

#include "core/calibration.h"
#include "core/metrics.h"
#include "drivers/point_files.h"
#include "drivers/synthetic.h"
#include "tests/support/test_support.h"

namespace vodom {
namespace {

TEST(AlignCli, RecoversTheTransformFromImagesAndAScanFile) {
  test::TempDir dir;
  synth::RigOptions rig;
  const synth::Renderer renderer(synth::make_scenario("static").scene, rig, 5);
  const std::string calib = (dir.path() / "stereoCalibration.yml").string();
  save_stereo_calibration(calib, renderer.calibration());
  std::vector<Eigen::Vector3d> raw;
  for (const auto& p : test::sphere_targets()) raw.push_back(renderer.T_left_rect() * p);
  cv::Mat left, right;
  renderer.render_spheres(raw, test::kSphereRadius, 9, left, right);
  cv::imwrite((dir.path() / "left.png").string(), left);
  cv::imwrite((dir.path() / "right.png").string(), right);

  const Pose T_scanner_odometer = test::make_pose({-0.1, 1.2, 0.05}, {-0.2, 0.4, 0.15});
  std::vector<Eigen::Vector3d> centres_scanner;
  for (const auto& p : test::sphere_targets()) centres_scanner.push_back(T_scanner_odometer * p);
  std::vector<Eigen::Vector3d> cloud_mm;
  for (const auto& p : test::scanner_cloud(centres_scanner, test::kSphereRadius, 0.001, 6)) cloud_mm.push_back(1e3 * p);
  save_ply_points((dir.path() / "scan.ply").string(), cloud_mm);

  const std::string out = (dir.path() / "stereoAlign.yml").string();
  std::string log;
  const std::string cmd = test::binary("vodom").string() + " align --calibration " + calib + " --left " +
                          (dir.path() / "left.png").string() + " --right " + (dir.path() / "right.png").string() +
                          " --scanner-cloud " + (dir.path() / "scan.ply").string() +
                          " --scanner-units mm --radius 75 --out " + out + " 2>&1";
  ASSERT_EQ(test::run_command(cmd, &log), 0) << log;
  EXPECT_NE(log.find("residual RMS"), std::string::npos) << log;
  EXPECT_NE(log.find("the fit agrees with it"), std::string::npos) << log;
  const StereoAlignment a = load_stereo_alignment(out);
  const Pose truth = T_scanner_odometer.inverse();
  EXPECT_LT((a.T_odometer_scanner.translation() - truth.translation()).norm(), 0.001) << log;
  EXPECT_LT(rotation_angle_deg(a.T_odometer_scanner.linear().transpose() * truth.linear()), 0.05) << log;

  // Rough seeds (5 cm off) instead of the search give the same answer.
  std::ofstream seeds(dir.path() / "seeds.txt");
  for (const auto& c : centres_scanner) seeds << 1e3 * (c.x() + 0.03) << ' ' << 1e3 * (c.y() - 0.02) << ' ' << 1e3 * (c.z() + 0.03) << '\n';
  seeds.close();
  ASSERT_EQ(test::run_command(test::binary("vodom").string() + " align --calibration " + calib + " --left " +
                                  (dir.path() / "left.png").string() + " --right " + (dir.path() / "right.png").string() +
                                  " --scanner-cloud " + (dir.path() / "scan.ply").string() + " --seeds " +
                                  (dir.path() / "seeds.txt").string() + " --scanner-units mm --radius 75 --out " + out +
                                  " 2>&1",
                              &log),
            0)
      << log;
  const StereoAlignment b = load_stereo_alignment(out);
  EXPECT_LT((b.T_odometer_scanner.translation() - truth.translation()).norm(), 0.001) << log;

  // Two points are not enough, and it says why.
  std::ofstream(dir.path() / "two.txt") << "0.1 0.2 1.0\n0.3 0.1 1.2\n";
  EXPECT_EQ(test::run_command(test::binary("vodom").string() + " align --calibration " + calib + " --left " +
                                  (dir.path() / "left.png").string() + " --right " +
                                  (dir.path() / "right.png").string() + " --scanner-points " +
                                  (dir.path() / "two.txt").string() + " 2>&1",
                              &log),
            1);
  EXPECT_NE(log.find("at least 3 spheres"), std::string::npos) << log;
  EXPECT_NE(log.find("do not fix a rigid transform"), std::string::npos) << log;
}

TEST(PrecisionCli, PrintsTheFitOverDistances) {
  test::TempDir dir;
  synth::RigOptions rig;
  rig.size = {640, 512};
  rig.noise_sigma = 2.0;
  std::string images;
  std::string calib;
  for (double z : {1.5, 3.0, 4.5}) {
    // Same image at every distance: what changes is the geometry, sigma_z = z^2 sigma_d / (f b).
    const synth::Renderer renderer(test::panel_scene(z), rig, 3);
    calib = (dir.path() / "c.yml").string();
    save_stereo_calibration(calib, renderer.calibration());
    cv::Mat left, right;
    renderer.render(Pose::Identity(), 0, left, right);
    const std::string l = (dir.path() / ("l" + std::to_string(z) + ".png")).string();
    const std::string r = (dir.path() / ("r" + std::to_string(z) + ".png")).string();
    cv::imwrite(l, left);
    cv::imwrite(r, right);
    images += " " + l + " " + r;
  }
  std::string log;
  ASSERT_EQ(test::run_command(test::binary("vodom").string() + " precision --calibration " + calib +
                                  " --rect 192,154,256,204" + images + " 2>&1",
                              &log),
            0)
      << log;
  // The fit's coefficient, and each distance's spread, against the geometry:
  // sigma_z = z^2 sigma_d / (f b), so the spread at 4.5 m is about nine times
  // that at 1.5 m.
  const auto at = log.find("sigma(z) = a z^2");
  ASSERT_NE(at, std::string::npos) << log;
  EXPECT_NE(log.find("predicted:"), std::string::npos) << log;
  std::vector<std::pair<double, double>> rows;  // depth, sigma
  std::istringstream lines(log);
  for (std::string line; std::getline(lines, line);) {
    std::istringstream words(line);
    std::string name;
    int points = 0;
    double depth = 0, mean_abs = 0, sigma = 0;
    if (words >> name >> points >> depth >> mean_abs >> sigma && name.find(".png") != std::string::npos) {
      rows.emplace_back(depth, sigma);
    }
  }
  ASSERT_EQ(rows.size(), 3u) << log;
  for (std::size_t i = 0; i < 3; ++i) EXPECT_NEAR(rows[i].first, 1.5 * (i + 1) + 0.0, 0.1) << log;
  EXPECT_GT(rows[2].second, 4.0 * rows[0].second) << log;
  EXPECT_LT(rows[2].second, 20.0 * rows[0].second) << log;
}

}  // namespace
}  // namespace vodom
