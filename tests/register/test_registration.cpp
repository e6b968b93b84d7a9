// Registration of rendered laser scans (register/registration.h): from the
// poses an odometer that drifts would give, to the true ones; and in a
// corridor, whose axis the geometry cannot fix, the odometer's pose kept.
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <cstdio>

#include "core/metrics.h"
#include "drivers/synthetic.h"
#include "register/registration.h"
#include "tests/support/test_support.h"

namespace vodom {
namespace {

std::vector<Eigen::Vector3d> positions(const std::vector<synth::ScanPoint>& scan) {
  std::vector<Eigen::Vector3d> out;
  out.reserve(scan.size());
  for (const auto& p : scan) out.push_back(p.position.cast<double>());
  return out;
}

// A drift of `k` steps: 1.5 cm and 0.3 degrees more at each.
Pose drift(int k) {
  Pose D = Pose::Identity();
  D.linear() = Eigen::AngleAxisd(0.3 * k * M_PI / 180.0, Eigen::Vector3d(0.3, 0.2, 1.0).normalized()).toRotationMatrix();
  D.translation() = 0.015 * k * Eigen::Vector3d(1.0, -0.5, 0.7).normalized();
  return D;
}

struct Errors {
  double mm = 0, deg = 0;
};

Errors largest_error(const std::vector<Pose>& poses, const std::vector<Pose>& truth) {
  Errors e;
  for (std::size_t i = 0; i < poses.size(); ++i) {
    e.mm = std::max(e.mm, 1e3 * (poses[i].translation() - truth[i].translation()).norm());
    e.deg = std::max(e.deg, rotation_angle_deg(poses[i].linear().transpose() * truth[i].linear()));
  }
  return e;
}

// The five stations of `stations` scanned at 0.5 degrees, registered from
// priors that drift by 1.5 cm and 0.3 degrees a station (up to 6 cm and
// 1.2 degrees: what an odometer gives over a long day, and more than
// vodom's own drift on this walk).
TEST(Registration, StationsFromDriftedPriorsToTheTruth) {
  const synth::SyntheticSource source(test::small_options("stations", 390));
  const std::vector<int> stations = source.station_frames();
  ASSERT_EQ(stations.size(), 5u);
  synth::ScanOptions scan;
  scan.step_deg = 0.5;
  std::vector<reg::ScanInput> inputs;
  std::vector<Pose> truth, priors;
  const Pose T_world_first = source.T_world_rect(stations[0]) * synth::scanner_mount();
  for (std::size_t k = 0; k < stations.size(); ++k) {
    reg::ScanInput in;
    in.name = std::to_string(k + 1);
    in.points = positions(source.scan(stations[k], scan));
    truth.push_back(T_world_first.inverse() * source.T_world_rect(stations[k]) * synth::scanner_mount());
    priors.push_back(truth.back() * drift(static_cast<int>(k)));
    in.prior = priors.back();
    inputs.push_back(std::move(in));
  }
  const reg::Result result = reg::register_scans(inputs, reg::Options{});
  std::vector<Pose> refined;
  for (const auto& s : result.scans) {
    EXPECT_TRUE(s.registered) << s.problem;
    EXPECT_TRUE(s.unconstrained.empty()) << s.unconstrained.front().text();
    refined.push_back(s.refined);
  }
  int pairs = 0;
  for (const auto& p : result.pairs) pairs += p.registered;
const Errors before = largest_error(priors, truth), after = largest_error(refined, truth);
  std::printf("[ figures  ] stations, 5 scans at 0.5 deg, %d pairs: largest error %.1f mm, %.2f deg before; "
              "%.3f mm, %.4f deg after\n",
              pairs, before.mm, before.deg, after.mm, after.deg);
  // The priors are far off (the test is not trivially met) ...
  EXPECT_GT(before.mm, 50.0);
  EXPECT_GT(before.deg, 1.0);
  // ... and the registration brings every station to the truth. Measured
  // 1.93 mm, 0.0092 deg (the pairs' rotations, 0.002 to 0.008 deg, carried
  // over 18 m of hall); bounds measured + half.
  EXPECT_LT(after.mm, 2.9);
  EXPECT_LT(after.deg, 0.014);
}

// A corridor with nothing along it within the scanner's range: its walls
// fix every direction but the axis. There the registration reports it and
// keeps the odometer's poses; across it, it corrects them.
TEST(Registration, ACorridorLeavesItsAxisToTheOdometer) {
  synth::Scene corridor = synth::make_scenario("line").scene;
  corridor.solids.clear();
  corridor.room = synth::Box{{-1.5, -2.0, -40.0}, {1.5, 1.2, 40.0}, {0, 1, 2, 3, 4, 4}};
  const synth::Renderer renderer(corridor, synth::RigOptions{}, 3);
  synth::ScanOptions scan;
  scan.step_deg = 0.5;
  scan.max_range_m = 20.0;  // the corridor's ends are 34 m away and more
  std::vector<reg::ScanInput> inputs;
  std::vector<Pose> truth;
  for (int k = 0; k < 3; ++k) {
    Pose T = Pose::Identity();
    T.translation() = Eigen::Vector3d(0.2 * k, 0.1, 3.0 * k);
    truth.push_back(T);
    reg::ScanInput in;
    in.name = std::to_string(k + 1);
    in.points = positions(renderer.scan(T, scan, 11 + k));
    // The odometer: 4 cm too far along the axis and 2 cm to the side a step.
    Pose prior = T;
    prior.translation() += k * Eigen::Vector3d(0.02, 0.0, 0.04);
    in.prior = prior;
    inputs.push_back(std::move(in));
  }
  const reg::Result result = reg::register_scans(inputs, reg::Options{});
  for (int k = 1; k < 3; ++k) {
    const reg::ScanResult& s = result.scans[static_cast<std::size_t>(k)];
    ASSERT_TRUE(s.registered) << s.problem;
    ASSERT_EQ(s.unconstrained.size(), 1u) << k;
    EXPECT_FALSE(s.unconstrained[0].rotation);
    EXPECT_GT(std::abs(s.unconstrained[0].axis.z()), 0.99) << s.unconstrained[0].text();
    const Eigen::Vector3d error = s.refined.translation() - truth[static_cast<std::size_t>(k)].translation();
    const double deg = rotation_angle_deg(s.refined.linear().transpose() * truth[static_cast<std::size_t>(k)].linear());
    std::printf("[ figures  ] corridor, scan %d: across the axis %.2f mm, along it %.1f mm off (the prior: %.0f "
                "mm), %.4f deg; %s unconstrained\n",
                k + 1, 1e3 * std::hypot(error.x(), error.y()), 1e3 * error.z(), 40.0 * k, deg,
                s.unconstrained[0].text().c_str());
    // Across the axis the walls correct the 2 cm a step (measured 0.28 and
    // 0.64 mm); along it the odometer's 4 cm a step stay (to 0.01 mm).
    EXPECT_LT(1e3 * std::hypot(error.x(), error.y()), 1.5);
    EXPECT_NEAR(1e3 * error.z(), 40.0 * k, 0.5);
    EXPECT_LT(deg, 0.008);  // measured 0.0044 and 0.0047 deg
  }
}

}  // namespace
}  // namespace vodom
