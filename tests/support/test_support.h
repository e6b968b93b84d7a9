// Shared helpers for the tests: temporary folders, the shared recordings,
// rendering small sequences, running the vodom binary.
#pragma once

#include <filesystem>
#include <optional>
#include <string>

#include "core/types.h"
#include "drivers/synthetic.h"

namespace vodom::test {

// A fresh folder under the system temp dir, removed with the object.
class TempDir {
 public:
  TempDir();
  ~TempDir();
  TempDir(const TempDir&) = delete;
  TempDir& operator=(const TempDir&) = delete;
  const std::filesystem::path& path() const { return path_; }
  std::string str() const { return path_.string(); }

 private:
  std::filesystem::path path_;
};

// ../shared/data (or $VODOM_SHARED_DATA) when it holds `name`, else empty.
std::optional<std::filesystem::path> shared_data(const std::string& name);

// Where the project's binaries are built.
std::filesystem::path binary(const std::string& name);

// Runs a command through the shell; returns the exit code, captures stdout.
int run_command(const std::string& command, std::string* output = nullptr);

// A rig for tests: reduced size, otherwise the defaults.
synth::SynthOptions small_options(const std::string& scenario, int frames, cv::Size size = {320, 256});

// Eight sphere targets in the odometer frame, spread over the field of view
// at 0.9 to 1.6 m, as one would set them up around the rig.
const std::vector<Eigen::Vector3d>& sphere_targets();
constexpr double kSphereRadius = 0.075;
// Points on the half of each sphere facing the scanner origin, with noise,
// plus a floor and scattered clutter: what a laser scan of the targets gives.
std::vector<Eigen::Vector3d> scanner_cloud(const std::vector<Eigen::Vector3d>& centres_scanner, double radius,
                                           double noise, std::uint32_t seed);

// A large textured panel facing the rig at distance z, alone in a bare room.
// Its pattern scales with z so that its image, and with it the matching
// precision in pixels, is the same at every distance.
synth::Scene panel_scene(double z);

// Pose from axis-angle and translation.
Pose make_pose(const Eigen::Vector3d& axis_angle, const Eigen::Vector3d& translation);

}  // namespace vodom::test
