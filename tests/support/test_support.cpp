// Implementation of the test helpers.
#include "tests/support/test_support.h"

#include <unistd.h>

#include <Eigen/Geometry>
#include <array>
#include <cstdio>
#include <cstdlib>
#include <random>
#include <vector>

namespace vodom::test {
namespace fs = std::filesystem;

TempDir::TempDir() {
  std::random_device rd;
  for (int attempt = 0; attempt < 100; ++attempt) {
    const fs::path p = fs::temp_directory_path() /
                       ("vodom-test-" + std::to_string(getpid()) + "-" + std::to_string(rd()));
    std::error_code ec;
    if (fs::create_directory(p, ec)) {
      path_ = p;
      return;
    }
  }
  throw std::runtime_error("cannot create a temporary folder");
}

TempDir::~TempDir() {
  std::error_code ec;
  fs::remove_all(path_, ec);
}

std::optional<fs::path> shared_data(const std::string& name) {
  const char* env = std::getenv("VODOM_SHARED_DATA");
  const fs::path root = env && *env ? fs::path(env) : fs::path(VODOM_SHARED_DATA_DEFAULT);
  std::error_code ec;
  if (fs::is_directory(root / name, ec)) return root / name;
  return std::nullopt;
}

fs::path binary(const std::string& name) { return fs::path(VODOM_BINARY_DIR) / name; }

int run_command(const std::string& command, std::string* output) {
  FILE* pipe = popen(command.c_str(), "r");
  if (!pipe) return -1;
  std::array<char, 4096> buffer{};
  std::string out;
  std::size_t n;
  while ((n = fread(buffer.data(), 1, buffer.size(), pipe)) > 0) out.append(buffer.data(), n);
  const int status = pclose(pipe);
  if (output) *output = out;
  return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
}

synth::SynthOptions small_options(const std::string& scenario, int frames, cv::Size size) {
  synth::SynthOptions o;
  o.scenario = scenario;
  o.frames = frames;
  o.rig.size = size;
  o.seed = 7;
  return o;
}

const std::vector<Eigen::Vector3d>& sphere_targets() {
  static const std::vector<Eigen::Vector3d> centres = {{-0.7, -0.45, 1.2}, {0.6, -0.5, 1.4},  {-0.1, 0.05, 0.9},
                                                       {0.75, 0.35, 1.25}, {-0.65, 0.45, 1.45}, {0.1, -0.3, 1.6},
                                                       {-0.3, -0.55, 1.0}, {0.3, 0.55, 1.05}};
  return centres;
}

std::vector<Eigen::Vector3d> scanner_cloud(const std::vector<Eigen::Vector3d>& centres_scanner, double radius,
                                           double noise, std::uint32_t seed) {
  std::mt19937 rng(seed);
  std::normal_distribution<double> g(0, 1);
  std::uniform_real_distribution<double> u(-1, 1);
  std::vector<Eigen::Vector3d> cloud;
  for (const auto& c : centres_scanner) {
    const Eigen::Vector3d towards_scanner = -c.normalized();
    for (int i = 0; i < 1500; ++i) {
      Eigen::Vector3d n(g(rng), g(rng), g(rng));
      n.normalize();
      if (n.dot(towards_scanner) < 0.1) continue;
      cloud.push_back(c + radius * n + noise * Eigen::Vector3d(g(rng), g(rng), g(rng)));
    }
  }
  for (int i = 0; i < 3000; ++i) cloud.emplace_back(2.0 * u(rng), 1.2 + noise * g(rng), 1.5 + u(rng));  // floor
  for (int i = 0; i < 300; ++i) cloud.emplace_back(2 * u(rng), 2 * u(rng), 1.5 + u(rng));              // clutter
  return cloud;
}

synth::Scene panel_scene(double z) {
  synth::Scene scene;
  scene.materials = {synth::Material{7, 0.5f, 0.0f, 1.0f},
                     synth::Material{41, 0.5f, 0.85f, static_cast<float>(0.02 * z)}};
  scene.room = synth::Box{{-60, -60, -60}, {60, 60, 60}, {}};
  synth::Box panel{{-3, -2.5, z}, {3, 2.5, z + 0.05}, {}};
  panel.material.fill(1);
  scene.solids.push_back(panel);
  return scene;
}

Pose make_pose(const Eigen::Vector3d& axis_angle, const Eigen::Vector3d& translation) {
  Pose T = Pose::Identity();
  const double angle = axis_angle.norm();
  if (angle > 0) T.linear() = Eigen::AngleAxisd(angle, axis_angle / angle).toRotationMatrix();
  T.translation() = translation;
  return T;
}

}  // namespace vodom::test
