// Scans registered from the odometer's poses (`vodom register`, docs/cli.md):
// point-to-plane ICP between the scans that overlap, started from the
// odometer's relative pose, then one pose graph over all stations with the
// ICP pairs as strong edges and the odometer's steps as weak ones. Open3D
// does the normals, the ICP and the graph (docs/architecture.md,
// "register/", says why); this file chooses the pairs, weighs them,
// and finds the directions the geometry leaves unconstrained, where the
// odometer's prior must win.
#pragma once

#include <Eigen/Core>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "core/types.h"

namespace vodom::reg {

using Matrix6d = Eigen::Matrix<double, 6, 6>;

struct Options {
  // The finest voxel of the ICP, metres; the two coarser levels are 2.5 and
  // 6.25 times it.
  double voxel_m = 0.04;
  // The largest distance between corresponding points at the coarsest
  // level: how far off a prior may be (the finer levels: 2 voxels of theirs).
  double start_distance_m = 0.6;
  // A pair is registered when, from the priors, at least this share of the
  // smaller scan's points lies near the other one.
  double min_overlap = 0.2;
  // A registration is kept when at least this share of the source's points
  // found a correspondence at the finest level.
  double min_fitness = 0.3;
  // Each scan is registered with at most this many others, those it
  // overlaps most.
  int max_pairs_per_scan = 4;
  // The scan (index into the input) whose pose holds the gauge.
  int fix = 0;
  // The odometer's step between consecutive scans, as a weak edge: standard
  // deviations of its error, growing with the length of the step.
  double prior_sigma_m = 0.01;
  double prior_sigma_per_m = 0.01;
  double prior_sigma_deg = 0.2;
  double prior_sigma_deg_per_m = 0.05;
  // A direction of motion is unconstrained when the surfaces' normals give
  // it less than this share of the geometry (rotations measured at the
  // scan's mean range).
  double unconstrained_share = 0.01;
};

// A scan reduced to what registration needs: voxel-downsampled clouds with
// normals at each level.
class PreparedScan {
 public:
  PreparedScan(const std::vector<Eigen::Vector3d>& points, const Options& options);
  std::size_t size(int level) const;  // points at a level, 0 the finest
  struct Levels;
  std::shared_ptr<const Levels> levels;
};

// A direction the geometry does not fix, in the frame it is reported in.
struct Direction {
  bool rotation = false;  // about `axis`, else along it
  Eigen::Vector3d axis = Eigen::Vector3d::UnitX();
  std::string text() const;  // "along (0.00, 0.00, 1.00)", "about (...)"
};

struct PairResult {
  int a = 0, b = 0;  // scan b registered onto scan a (T_a_b)
  double overlap = 0;
  bool registered = false;
  std::string problem;  // why not, when not
  double fitness = 0, rmse_m = 0;
  Pose T_a_b_start = Pose::Identity(), T_a_b = Pose::Identity();
  // Information of T_a_b's error, b's frame, (rx ry rz tx ty tz), with the
  // unconstrained directions taken out.
  Matrix6d information = Matrix6d::Zero();
  std::vector<Direction> unconstrained;  // in a's frame
};

// One pair by ICP from a starting pose.
PairResult register_pair(const PreparedScan& a, const PreparedScan& b, const Pose& T_a_b_start,
                         const Options& options);
// The share of b's points near a's (the coarsest level) with b placed by T_a_b.
double overlap(const PreparedScan& a, const PreparedScan& b, const Pose& T_a_b, const Options& options);

struct ScanInput {
  std::string name;
  std::vector<Eigen::Vector3d> points;  // scanner frame, metres
  std::optional<Pose> prior;            // the odometer's scanner pose; none: not registered
};

struct ScanResult {
  bool registered = false;  // placed by at least one ICP pair
  std::string problem;      // why not, when not
  Pose prior = Pose::Identity(), refined = Pose::Identity();
  double correction_mm = 0, correction_deg = 0;  // refined against prior
  std::vector<Direction> unconstrained;          // in the poses' frame
  double fitness = 0, rmse_m = 0, overlap = 0;   // of its best pair (by fitness)
};

struct Result {
  std::vector<PairResult> pairs;
  std::vector<ScanResult> scans;  // in the input's order
  // The scans as registration prepared them (null: not prepared), for more
  // pairs of the same scans (`--compare`).
  std::vector<std::shared_ptr<const PreparedScan>> prepared;
};

Result register_scans(const std::vector<ScanInput>& scans, const Options& options);

}  // namespace vodom::reg
