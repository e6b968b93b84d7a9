// How the sequence tests judge a trajectory: errors along the whole path
// (from the same start, no alignment), the ATE, the end, and for closed
// loops the angle turned; bounds per scenario and profile; and the two
// trajectories every bound must reject (a frozen odometer, and one that
// drifts 1 % of the distance and 0.1 deg/m).
#pragma once

#include <optional>
#include <string>
#include <vector>

#include "core/types.h"

namespace vodom::test {

struct PathErrors {
  double path_length_m = 0;     // of the truth
  double max_position_m = 0;    // largest |p_est - p_true| over the path, both relative to their first pose
  double max_rotation_deg = 0;  // largest angle of R_true^T R_est over the path
  double ate_m = 0;             // RMSE after the best rigid alignment (Umeyama)
  double end_position_m = 0;
  double end_rotation_deg = 0;
  // The scale of the best similarity taking the estimated positions onto
  // the true ones (Umeyama): 1.01 when every step is 1 % too long; 0 when the
  // estimate does not move.
  double scale = 0;
  // Signed angle turned about the world's vertical, summed step by step:
  // a closed loop turns 360 degrees whether or not it ends where it began.
  double turned_truth_deg = 0, turned_estimate_deg = 0;
  // Scan stations: runs of at least five frames where the truth stands still.
  int stations = 0;
  // Largest error of the motion from one station to the next (each at its
  // last frame): what pre-aligns consecutive scans.
  double station_position_m = 0, station_rotation_deg = 0;
  // Largest movement of the estimate while the truth stands.
  double hold_position_m = 0, hold_rotation_deg = 0;
};

// `truth` and `estimate` index-aligned; `vertical` is the world's up/down
// axis in the frame of the truth's first pose.
PathErrors path_errors(const std::vector<Pose>& truth, const std::vector<Pose>& estimate,
                       const Eigen::Vector3d& vertical);

// An upper bound on each figure (metres, degrees); unset: not judged.
struct Bounds {
  std::optional<double> max_position_m, max_rotation_deg, ate_m, end_position_m, end_rotation_deg;
  std::optional<double> turned_deg;  // |turned estimate - turned truth|
  std::optional<double> station_position_m, station_rotation_deg, hold_position_m, hold_rotation_deg;
  // |scale - scale_centre| must stay below scale_tolerance: 1 for an
  // odometer measured against a truth of the right scale, the measured
  // value for the reference method (and for kitti-turn, whose ground truth
  // is not to scale).
  double scale_centre = 1.0;
  std::optional<double> scale_tolerance;
  // The thesis' method is a reference: its figures are held near what it
  // measures, from below as well (a change either way means the method
  // changed). Each figure must stay above this share of its bound.
  double floor_share = 0.0;
};

// One line per figure outside its bound, naming it: empty when all pass.
std::vector<std::string> violations(const PathErrors& errors, const Bounds& bounds);

// The two odometers every test must reject, built from the truth: one that
// never moves, and one whose every step is 1 % too long and turns 0.1 deg
// per metre about the vertical too much.
std::vector<Pose> frozen(const std::vector<Pose>& truth);
std::vector<Pose> drifting(const std::vector<Pose>& truth, const Eigen::Vector3d& vertical);

// "name: 1.234 (bound 2.000)" for the test log.
std::string describe(const PathErrors& errors);

}  // namespace vodom::test
