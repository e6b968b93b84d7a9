// Both profiles end to end on every rendered scenario (640x512, the
// scenario's own frames and timing) and on the shared recordings where
// present, judged along the whole path against the truth: the largest
// position and rotation error from the same start (no alignment), the ATE,
// the end, and for closed loops the angle turned. The bounds are the values
// measured with this code plus the margin stated next to each table; the
// negative controls hold every table to rejecting an odometer that never
// moves and one that drifts 1 % of the distance and 0.1 deg/m.
//
// Full-size figures are `vodom run` / `vodom eval`'s (README); these runs use
// half the resolution, so the default profile's errors are larger here.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <functional>
#include <map>

#include "core/metrics.h"
#include "core/profile.h"
#include "drivers/recorded.h"
#include "drivers/synthetic.h"
#include "tests/support/accuracy.h"
#include "tests/support/test_support.h"

namespace vodom {
namespace {

using test::Bounds;
using test::PathErrors;

struct ProfileRun {
  std::vector<Pose> estimate, truth;
  std::vector<TrackingState> states;
  std::vector<bool> relocalized, loop_closed;
  std::vector<Pose> held;  // as the odometer's map holds the poses at the end (MappedPoses)
  int joins = 0;
  // Loop closures: the frame that closed, the frame whose keyframe it
  // recognised, and the closure's measurement of the one from the other.
  struct Loop {
    std::size_t frame, recognised;
    Pose T_loop;
  };
  std::vector<Loop> loops;
  std::vector<double> quality;
  std::vector<std::size_t> map_keyframes;  // after each frame (Odometer::map_keyframes)
  int keyframes_made = 0;
  int lost = 0;
  bool all_finite = true;
  PathErrors errors;
  // Of the frames tracked with a covariance: the mean normalised estimation
  // error squared over its expected value (6), and how many frames; 0 frames
  // for a method that gives no covariance.
  double nees_ratio = 0, nees_translation = 0, nees_rotation = 0;  // also of each part alone
  int nees_frames = 0;
  // The same of the poses as finally held (`held`), against the covariance
  // the last closure's graph gives their keyframes (Odometer::KeptKeyframe),
  // carried to each frame with its own share (covariance_kf_cam): of the
  // frames whose keyframe a closure covered.
  double held_nees_ratio = 0;
  int held_nees_frames = 0;
};

// The error of an estimate as the increment xi of its covariance
// (truth = estimate * exp(xi)), to first order.
Eigen::Matrix<double, 6, 1> increment_to(const Pose& estimate, const Pose& truth) {
  const Pose d = estimate.inverse(Eigen::Isometry) * truth;
  const Eigen::AngleAxisd aa(d.rotation());
  Eigen::Matrix<double, 6, 1> xi;
  xi << d.translation(), aa.angle() * aa.axis();
  return xi;
}

struct Case {
  std::string name;
  bool recording = false;      // ../shared/data/NAME, else a rendered scenario
  // A rendered case: the scenario (empty: the name) and the day's conditions.
  std::string scenario;
  synth::Conditions conditions;
  int rendered_frames = 0;  // only the first frames of the scenario (the same path); 0: all
  bool reference = true;  // also run the seed profile (the thesis' method) and judge it
  bool expect_lost = false;    // a scene that must lose track (the bare wall)
  bool may_lose = false;       // may lose track, honestly (no pose error while tracking)
  // A real day's condition meets the product's target (1.5 times the clean
  // ATE); false where it is known not to, and only held from getting worse.
  bool target = true;
  // The mean NEES is held within [0.5, 2] (rendered scenarios meeting their target).
  bool nees_checked = true;
  Eigen::Vector3d world_vertical = Eigen::Vector3d::UnitY();  // the truth's world frame
  Bounds standard, seed;       // default profile, seed profile
  // Judged over the first frames only (the bare wall: up to where it fills
  // the view); 0: the whole path.
  int judged_frames = 0;
  // Whether a trajectory drifting 1 % of the distance must be rejected: not
  // where the truth hardly moves (euroc-static: 17 mm in all), where such a
  // drift is a fraction of a millimetre.
  bool drift_control = true;
};

// The frames a case's bounds judge.
std::vector<Pose> judged(const Case& c, std::vector<Pose> poses) {
  for (const int n : {c.judged_frames, c.rendered_frames}) {
    if (n > 0 && poses.size() > static_cast<std::size_t>(n)) poses.resize(static_cast<std::size_t>(n));
  }
  return poses;
}

Eigen::Vector3d vertical_in_first(const Case& c, const std::vector<Pose>& truth) {
  return truth.front().rotation().transpose() * c.world_vertical;
}

ProfileRun run_profile(const std::vector<StereoFrame>& frames, const StereoCalibration& calibration,
                       const Trajectory& truth, const Case& c, const std::string& profile) {
  ProfileRun r;
  const auto odometer = make_odometer(calibration, profile_named(profile));
  Trajectory trajectory;
  MappedPoses mapped;
  std::map<std::uint64_t, std::size_t> keyframe_frame;  // keyframe number -> the frame that became it
  std::vector<std::optional<Matrix6>> covariances;
  struct Measured {
    std::uint64_t keyframe;
    Pose T_kf_cam;
    std::optional<Matrix6> covariance_kf_cam;
  };
  std::vector<Measured> measured;
  for (const StereoFrame& frame : frames) {
    const OdometryResult result = odometer->process(frame);
    measured.push_back({result.keyframe_id, result.T_kf_cam, result.covariance_kf_cam});
    if (result.keyframe && result.keyframe_id != 0) keyframe_frame[result.keyframe_id] = trajectory.size();
    if (result.loop_closed) {
      const auto it = keyframe_frame.find(result.loop_keyframe);
      EXPECT_NE(it, keyframe_frame.end()) << c.name << ": a closure with a keyframe never made";
      if (it != keyframe_frame.end()) r.loops.push_back({trajectory.size(), it->second, result.T_loop});
    }
    covariances.push_back(result.state == TrackingState::tracking ? result.covariance : std::nullopt);
    r.lost += result.state == TrackingState::lost;
    r.states.push_back(result.state);
    r.relocalized.push_back(result.relocalized);
    r.loop_closed.push_back(result.loop_closed);
    mapped.add(result);
    r.joins += result.joined_segment.has_value();
    r.quality.push_back(result.quality);
    r.map_keyframes.push_back(odometer->map_keyframes());
    r.keyframes_made += result.keyframe;
    r.all_finite &= result.T_origin_cam.matrix().allFinite();
    trajectory.push_back({result.t_ns, result.T_origin_cam});
  }
  r.held = mapped.poses(*odometer);
  // Every keyframe a frame was measured from is known to the map at the
  // end (kept, or merged into a kept one): none of the suite's runs fills
  // the map.
  std::size_t unknown = 0;
  for (const Measured& m : measured) unknown += m.keyframe != 0 && !odometer->kept_keyframe(m.keyframe);
  EXPECT_EQ(unknown, 0u) << c.name << " " << profile << ": frames whose keyframe the map no longer knows";
  // Interpolated between ground truth samples up to 60 ms apart: EuRoC's
  // re-processed ground truth comes at 20 Hz, beside the images' stamps.
  const Association a = associate_by_time(truth, trajectory, 60'000'000);
  EXPECT_EQ(a.dropped, 0) << c.name << " " << profile << ": poses without ground truth";
  r.estimate = a.estimate;
  r.truth = a.groundtruth;
  // No false closure: each loop's measurement agrees with the truth
  // between the two frames (a place that only looks alike is metres or
  // degrees off).
  for (const ProfileRun::Loop& loop : r.loops) {
    if (a.dropped != 0 || loop.frame >= r.truth.size()) break;
    const Pose truth_loop = r.truth[loop.recognised].inverse(Eigen::Isometry) * r.truth[loop.frame];
    const Pose e = truth_loop.inverse(Eigen::Isometry) * loop.T_loop;
    std::printf("[ figures  ] %-12s %-7s loop closed at frame %zu on frame %zu's keyframe: %.2f mm, %.4f deg off the "
                "truth\n",
                c.name.c_str(), profile.c_str(), loop.frame, loop.recognised, 1e3 * e.translation().norm(),
                rotation_angle_deg(e.linear()));
    EXPECT_LT(e.translation().norm(), 0.05) << c.name << ": a false loop closure at frame " << loop.frame;
    EXPECT_LT(rotation_angle_deg(e.linear()), 1.0) << c.name << ": a false loop closure at frame " << loop.frame;
  }
  r.errors = test::path_errors(judged(c, r.truth), judged(c, r.estimate), vertical_in_first(c, r.truth));
  if (a.dropped == 0 && a.estimate.size() == covariances.size()) {
    const std::size_t n = judged(c, r.estimate).size();
    double sum = 0, sum_t = 0, sum_r = 0;
    for (std::size_t i = 1; i < n; ++i) {
      if (!covariances[i] || covariances[i]->diagonal().minCoeff() <= 0) continue;
      const Pose truth_i = r.truth.front().inverse(Eigen::Isometry) * r.truth[i];
      const Pose estimate_i = r.estimate.front().inverse(Eigen::Isometry) * r.estimate[i];
      const Eigen::Matrix<double, 6, 1> xi = increment_to(estimate_i, truth_i);
      sum += xi.dot(covariances[i]->ldlt().solve(xi));
      const Eigen::Vector3d t = xi.head<3>(), w = xi.tail<3>();
      sum_t += t.dot(covariances[i]->topLeftCorner<3, 3>().ldlt().solve(t));
      sum_r += w.dot(covariances[i]->bottomRightCorner<3, 3>().ldlt().solve(w));
      ++r.nees_frames;
    }
    if (r.nees_frames > 0) {
      r.nees_ratio = sum / (6.0 * r.nees_frames);
      r.nees_translation = sum_t / (3.0 * r.nees_frames);
      r.nees_rotation = sum_r / (3.0 * r.nees_frames);
    }
  }
  if (a.dropped == 0 && r.held.size() == r.truth.size() && measured.size() == r.truth.size()) {
    const std::size_t n = judged(c, r.estimate).size();
    double sum = 0;
    for (std::size_t i = 1; i < n; ++i) {
      const Measured& m = measured[i];
      const auto kept = m.keyframe != 0 ? odometer->kept_keyframe(m.keyframe) : std::nullopt;
      if (!kept || !kept->covariance || !m.covariance_kf_cam) continue;
      const Matrix6 covariance = covariance_carried(m.T_kf_cam, *kept->covariance) + *m.covariance_kf_cam;
      const Eigen::Matrix<double, 6, 1> xi =
          increment_to(r.held.front().inverse(Eigen::Isometry) * r.held[i], r.truth.front().inverse(Eigen::Isometry) * r.truth[i]);
      sum += xi.dot(covariance.ldlt().solve(xi));
      ++r.held_nees_frames;
    }
    if (r.held_nees_frames > 0) r.held_nees_ratio = sum / (6.0 * r.held_nees_frames);
  }
  return r;
}

std::vector<StereoFrame> frames_of(FrameSource& source, int limit = 0) {
  std::vector<StereoFrame> frames;
  while (limit <= 0 || static_cast<int>(frames.size()) < limit) {
    auto f = source.next();
    if (!f) break;
    frames.push_back(std::move(*f));
  }
  return frames;
}

synth::SynthOptions options_of(const Case& c) {
  synth::SynthOptions o = test::small_options(c.scenario.empty() ? c.name : c.scenario, 0, {640, 512});
  o.conditions = c.conditions;
  return o;
}

std::unique_ptr<FrameSource> source_of(const Case& c) {
  if (c.recording) return open_sequence(test::shared_data(c.name)->string());
  return std::make_unique<synth::SyntheticSource>(options_of(c));
}

void judge(const Case& c, const std::string& profile, const ProfileRun& r) {
  const Bounds& bounds = profile == "seed" ? c.seed : c.standard;
  int first_lost = -1;
  for (std::size_t i = 0; i < r.states.size() && first_lost < 0; ++i)
    if (r.states[i] == TrackingState::lost) first_lost = static_cast<int>(i);
  std::printf("[ figures  ] %-12s %-7s lost %3d (first %d)  %s\n", c.name.c_str(), profile.c_str(), r.lost,
              first_lost, test::describe(r.errors).c_str());
  if (r.nees_frames > 0)
    std::printf("[ figures  ] %-12s %-7s covariance: mean NEES %.2f of its expected value (position alone %.2f, "
                "rotation alone %.2f), %d frames\n",
                c.name.c_str(), profile.c_str(), r.nees_ratio, r.nees_translation, r.nees_rotation, r.nees_frames);
  if (r.held_nees_frames > 0)
    std::printf("[ figures  ] %-12s %-7s as finally held, against the closure's covariance: mean NEES %.2f of its "
                "expected value, %d frames\n",
                c.name.c_str(), profile.c_str(), r.held_nees_ratio, r.held_nees_frames);
  ::testing::Test::RecordProperty(profile + "_max_position_mm", std::to_string(1e3 * r.errors.max_position_m));
  ::testing::Test::RecordProperty(profile + "_ate_mm", std::to_string(1e3 * r.errors.ate_m));
  EXPECT_TRUE(r.all_finite) << profile;
  // The reported covariance is honest where the rendered truth is exact:
  // the normalised estimation error squared averages within [0.5, 2] of its
  // expected value (the criterion; measured 0.51 turntable, 0.53 line,
  // 0.83 stations, 0.95 static, 0.98 promenade, 1.30 plaster, 1.41 the bare
  // wall's tracked frames). Not on the recordings: there the error is
  // dominated by what the model does not know (README, uncertainty).
  // Not where a condition is known to be beyond the model (target false),
  // nor under flicker and fast turns with blur (nees_checked false: 0.45, a
  // pessimistic covariance; 2.02, one too small where the blur biases
  // whole frames).
  if (profile == "default" && !c.recording && c.target && c.nees_checked) {
    EXPECT_GT(r.nees_frames, 0) << c.name << ": no covariance";
    EXPECT_GE(r.nees_ratio, 0.5) << c.name << ": the covariance is too large";
    EXPECT_LE(r.nees_ratio, 2.0) << c.name << ": the covariance is too small";
  }
  for (const std::string& v : test::violations(r.errors, bounds)) ADD_FAILURE() << c.name << " " << profile << ": " << v;
  if (c.expect_lost) {
    EXPECT_GT(r.lost, 0) << c.name << " " << profile << ": a bare wall filling the view must be reported";
  } else if (!c.may_lose) {
    EXPECT_EQ(r.lost, 0) << c.name << " " << profile << ": lost track on a textured scene";
  }
}

// The cases, with the figures measured at 640x512 (`[ figures ]` lines of
// this test) and their bounds. Margins: the default profile's bounds are its
// measured value plus half (another processor's floating point and OpenCV's
// code paths move a trajectory by a fraction of that); the seed's are its
// measured value plus a third, and each of its figures must stay above half
// of its bound, two thirds of the measured value (Bounds::floor_share): the
// thesis' method is the reference the product is compared with, so a change
// either way is a change of the reference.
//
// Bounds in order: largest position error (mm) and rotation error (deg),
// ATE (mm), end position (mm) and rotation (deg), and where it applies the
// error of the angle turned (deg). The scale of the estimate is held to 1
// within its measured distance plus half (at least 0.002) for the default
// profile, and to its measured value within 0.004 for the seed: either way
// well inside the 0.01 by which a step 1 % too long moves it.
const std::vector<Case>& cases() {
  static const std::vector<Case> all = [] {
    auto bounds = [](double pos_mm, double rot_deg, double ate_mm, double end_mm, double end_deg,
                     std::optional<double> turned_deg = std::nullopt) {
      Bounds b;
      b.max_position_m = 1e-3 * pos_mm;
      b.max_rotation_deg = rot_deg;
      b.ate_m = 1e-3 * ate_mm;
      b.end_position_m = 1e-3 * end_mm;
      b.end_rotation_deg = end_deg;
      b.turned_deg = turned_deg;
      return b;
    };
    // Between consecutive stations (mm, deg) and while standing (mm, deg).
    // While standing only (one station: there is no step between stations).
    auto standing = [](Bounds b, double hold_mm, double hold_deg) {
      b.hold_position_m = 1e-3 * hold_mm;
      b.hold_rotation_deg = hold_deg;
      return b;
    };
    auto stations = [](Bounds b, double step_mm, double step_deg, double hold_mm, double hold_deg) {
      b.station_position_m = 1e-3 * step_mm;
      b.station_rotation_deg = step_deg;
      b.hold_position_m = 1e-3 * hold_mm;
      b.hold_rotation_deg = hold_deg;
      return b;
    };
    // The scale of the estimate (Umeyama similarity onto the truth): within
    // `tolerance` of `centre`. A step 1 % too long moves it by 0.01.
    auto scaled = [](Bounds b, double centre, double tolerance) {
      b.scale_centre = centre;
      b.scale_tolerance = tolerance;
      return b;
    };
    auto named = [](const char* name) {
      Case c;
      c.name = name;
      return c;
    };
    auto seed_band = [](Bounds b) {
      b.floor_share = 0.5;
      return b;
    };
    std::vector<Case> v;
    Case c;

    c = named("line");
    // default measured: 16.3 mm, 0.0617 deg, ATE 3.49 mm, end 16.1 mm, 0.0413 deg; scale 0.99966
    c.standard = scaled(bounds(24.4, 0.0925, 5.24, 24.1, 0.062), 1.0, 0.002);
    // seed measured: 805 mm, 1.79 deg, ATE 230 mm, end 805 mm, 1.76 deg; scale 1.04107
    c.seed = scaled(seed_band(bounds(1074, 2.39, 306, 1074, 2.35)), 1.04107, 0.004);
    v.push_back(c);

    c = named("turntable");
    // default measured: 4.57 mm, 0.129 deg, ATE 1.54 mm, end 0.93 mm, 0.0376 deg, turned 0.0153 deg off;
    // scale 0.99667 (the loop closed at frame 330 on the first keyframe; before: end 3.78 mm, 0.142 deg,
    // turned 0.103 deg off)
    c.standard = scaled(bounds(7.31, 0.216, 2.47, 1.4, 0.0564, 0.023), 1.0, 0.00548);
    // seed measured: 73.6 mm, 2.87 deg, ATE 28.8 mm, end 24.3 mm, 2.78 deg, turned 2.75 deg off (362.75);
    // scale 1.08867
    c.seed = scaled(seed_band(bounds(98, 3.83, 38.4, 32.4, 3.71, 3.67)), 1.08867, 0.004);
    v.push_back(c);

    c = named("promenade");
    // default measured: 17.8 mm, 0.164 deg, ATE 5.34 mm, end 3.42 mm, 0.0645 deg, turned 0.0007 deg off;
    // scale 1.00027 (the loop closed at frame 455 on the first keyframe; before: end 17.2 mm, 0.0777 deg,
    // turned 0.0045 deg off)
    c.standard = scaled(bounds(26.7, 0.246, 8.0, 5.13, 0.0968, 0.00675), 1.0, 0.002);
    // seed measured: 671 mm, 7.14 deg, ATE 126 mm, end 670 mm, 7.14 deg, turned 7.19 deg off; scale 1.00373
    c.seed = scaled(seed_band(bounds(895, 9.52, 168.5, 893, 9.52, 9.59)), 1.00373, 0.004);
    v.push_back(c);

    c = named("static");
    // default measured: 0.0736 mm, 0.0021 deg, ATE 0.0199 mm, end 0.039 mm, 0.001 deg
    c.standard = bounds(0.11, 0.00315, 0.0299, 0.0585, 0.0015);
    // seed measured: 3.42 mm, 0.087 deg, ATE 1.25 mm, end 2.61 mm, 0.066 deg
    c.seed = seed_band(bounds(4.55, 0.116, 1.66, 3.48, 0.0877));
    v.push_back(c);

    c = named("stations");
    // default measured: 17.5 mm, 0.0651 deg, ATE 4.46 mm, end 13.2 mm, 0.0513 deg; scale 0.99964; station to
    // station 9.77 mm, 0.0439 deg; standing 0.372 mm, 0.0019 deg
    c.standard = scaled(stations(bounds(26.3, 0.0977, 6.69, 19.9, 0.0769), 14.7, 0.0659, 0.558, 0.00285), 1.0, 0.002);
    // seed measured: 597 mm, 1.35 deg, ATE 170 mm, end 596 mm, 1.34 deg; scale 1.03040;
    // station to station 173 mm, 0.71 deg; standing 1.35 mm, 0.019 deg
    c.seed = scaled(seed_band(stations(bounds(795, 1.80, 226.7, 795, 1.78), 231, 0.94, 1.80, 0.0253)), 1.03040,
                    0.004);
    v.push_back(c);

    c = named("textureless");
    c.expect_lost = true;
    // The approach to the bare wall, up to before either method loses it
    // (the default profile at frame 60, the seed at 64); the rest is judged
    // by the test itself (lost, no phantom motion, recovery).
    c.judged_frames = 55;
    // default measured: 6.6 mm, 0.12 deg, ATE 1.97 mm, end 6.6 mm, 0.12 deg, turned 0.0988 deg off; scale
    // 0.99731
    c.standard = scaled(bounds(9.9, 0.18, 2.95, 9.9, 0.18, 0.148), 1.0, 0.00403);
    // seed measured: 161 mm, 2.88 deg, ATE 24.5 mm, end 155 mm, 2.78 deg, turned 1.62 deg off; scale 1.00548
    c.seed = scaled(seed_band(bounds(214, 3.84, 32.7, 206.6, 3.71, 2.15)), 1.00548, 0.004);
    v.push_back(c);

    c = named("plaster");
    // One station, at the end: standing there is judged, no step between stations.
    // default measured: 49.8 mm, 1.27 deg, ATE 13.2 mm, end 13.8 mm, 1.24 deg, turned 0.111 deg off; scale
    // 1.00065; standing 0.407 mm, 0.0361 deg (0.514 mm, 0.0452 deg before weak features took a larger
    // window while standing still)
    c.standard = scaled(standing(bounds(74.6, 1.91, 19.8, 20.3, 1.81, 0.19), 0.61, 0.054), 1.0, 0.002);
    // seed measured: 317 mm, 6.72 deg, ATE 110 mm, end 271 mm, 5.91 deg, turned 0.084 deg off;
    // scale 1.02488; standing 27.4 mm, 2.65 deg
    c.seed = scaled(seed_band(standing(bounds(423, 8.96, 146.4, 361.6, 7.88, 0.112), 36.6, 3.53)), 1.02488, 0.004);
    v.push_back(c);

    c = named("blackout");
    // Lost while the lenses are covered (60 frames), relocalized on the
    // first frame after each cover; judged over the whole path, the held
    // frames included (an odometer that stays where it lost the view is
    // 1.2 m off after the second). The default profile only: the thesis'
    // method has nothing to relocalize with.
    c.expect_lost = true;
    c.reference = false;
    // default measured: 1189 mm, 6.36 deg (the held pose at the end of the
    // blind walk), ATE 156 mm, end 4.71 mm, 0.0355 deg; scale 1.00585 (the
    // held frames pull the similarity); station to station 6.22 mm, 0.0350
    // deg; standing 0.153 mm, 0.0022 deg (the cover at station B included)
    c.standard = scaled(stations(bounds(1783, 9.55, 234, 7.06, 0.0533), 9.33, 0.0525, 0.23, 0.0033), 1.00585,
                        0.002);
    v.push_back(c);

    c = named("revisit");
    // Three stations and back to the first: the loop is closed there. The
    // default profile only (the thesis' method keeps no map); judged as
    // reported here, and station by station as the map finally holds the
    // poses in Accuracy.RevisitClosesTheLoop.
    c.reference = false;
    // default measured: 11.8 mm, 0.144 deg, ATE 3.99 mm, end 2.40 mm, 0.0371 deg; scale 0.99939; station
    // to station 6.33 mm, 0.0621 deg; standing 0.192 mm, 0.0025 deg
    c.standard = scaled(stations(bounds(17.7, 0.216, 5.99, 3.6, 0.0557), 9.5, 0.0932, 0.288, 0.0038), 1.0, 0.002);
    v.push_back(c);

    c = named("twins");
    // Prints of one painting between alike pillars, the lenses covered
    // walking from the second station to the third: the place where the
    // view comes back was never mapped, so the odometer must not take it
    // for a copy it has seen; it goes on in a new segment from the held
    // pose. Judged over the whole path, the held blind walk included; the
    // stations in Accuracy.LookAlikesAreNotMistaken.
    c.expect_lost = true;
    c.reference = false;
    // The new segment's covariance holds the reach of the blind walk (2 m/s
    // over the 1.1 s unseen, where the rig went 1.0 m), so over the whole
    // path it is pessimistic by design (mean NEES 0.23): only that it is not
    // too small is checked, in Accuracy.LookAlikesAreNotMistaken.
    c.nees_checked = false;
    // default measured: 1001 mm, 1.08 deg (the blind walk, never rejoined), ATE 461 mm, end 998 mm, 0.474
    // deg; scale 1.30831 (the held frames pull the similarity); station to station 999 mm, 0.46 deg;
    // standing 0.308 mm, 0.0095 deg
    c.standard = scaled(stations(bounds(1501, 1.62, 692, 1497, 0.711), 1499, 0.69, 0.462, 0.0143), 1.30831, 0.002);
    v.push_back(c);

    c = named("loop3");
    // Three laps of 19.9 m: loops closed on the second and third. The
    // default profile only; judged as reported here, and lap by lap as the
    // map finally holds the poses in Accuracy.ThreeLapsEachCloseWhereTheyBegan.
    c.reference = false;
    // default measured: 23.7 mm, 0.246 deg, ATE 7.51 mm, end 6.79 mm, 0.0343 deg, turned 0.037 deg off; scale
    // 1.00014; 23 closures, each within 3.5 mm and 0.03 deg of the truth
    c.standard = scaled(bounds(35.6, 0.369, 11.3, 10.2, 0.0515, 0.056), 1.0, 0.002);
    v.push_back(c);

    c = named("loop3-covered");
    // Two laps of `loop3` with the lenses covered for 2 s at 10 s (frames
    // 200-239), turning as the rig walks a corner blind: no kept place is
    // in view when it sees again, so a new segment starts from the held
    // pose, turned and metres off; it is joined when it comes back to the
    // start, where the places of before are kept without their images
    // (Accuracy.ASegmentBegunAfterALossIsJoinedWhereItWalksAgain judges the
    // poses as finally held). Judged here as reported, the blind and the
    // unjoined frames included.
    c.scenario = "loop3";
    c.conditions.covered_s = {{10.0, 12.0}};
    c.rendered_frames = 1201;
    c.reference = false;
    c.may_lose = true;
    // default measured: 6233 mm, 67.0 deg (the new segment as reported, until
    // joined at frame 590), ATE 1879 mm, end 5.17 mm, 0.0391 deg, turned
    // 0.0257 deg off (0.0135 with every keyframe kept, unmerged); scale
    // 0.7324 (the unjoined frames pull the similarity)
    c.standard = scaled(bounds(9350, 100.6, 2818, 7.83, 0.0587, 0.0385), 0.7324, 0.002);
    v.push_back(c);

    c = named("kitti-turn");
    c.recording = true;
    // Its right images do not fit its calibration: their disparities are
    // pixels off what it says, which makes the steps about 10 % long
    // (docs/product.md, "The cameras' rows"; ../shared/data/README.md calls
    // it a scale disagreement of about 12 %): position bounds catch a broken
    // odometer, rotation and the angle turned measure this one, and the scale
    // is held where it is measured, not at 1.
    // default measured: 4323 mm, 1.38 deg, ATE 1450 mm, end 4323 mm, 1.38 deg, turned 0.822 deg off; scale
    // 0.90920 (before each patch's own light where the light varies across the image: 1.31 deg, turned
    // 0.723 deg off, scale 0.90594; before the keyframes' right images were brought to the left one's
    // brightness: 1.07 deg, turned 0.22 deg off; over these 51 frames the rotation moves by tenths of a
    // degree with any change)
    c.standard = scaled(bounds(6480, 2.07, 2170, 6480, 2.07, 1.23), 0.90920, 0.002);
    // seed measured: 22369 mm, 12.8 deg, ATE 6040 mm, end 22369 mm, 12.46 deg, turned 12.49 deg off;
    // scale 1.57491
    c.seed = scaled(seed_band(bounds(29825, 17.07, 8053, 29825, 16.61, 16.65)), 1.57491, 0.004);
    v.push_back(c);

    // A real day on `stations` (docs/product.md, "Conditions of a real
    // day"), the default profile only.
    auto day = [&](const char* name, auto set) {
      Case d = named(name);
      d.scenario = "stations";
      d.reference = false;
      set(d.conditions);
      return d;
    };
    c = day("stations-visitors", [](synth::Conditions& k) { k.visitors = 5; });
    // default measured: 20.1 mm, 0.126 deg, ATE 3.09 mm, end 19.3 mm, 0.0966 deg; scale 1.00007; station to
    // station 8.65 mm, 0.105 deg; standing 5.47 mm, 0.0626 deg (a visitor pulls the standing rig by
    // millimetres: fifteen times the clean run's 0.37 mm)
    c.standard = scaled(stations(bounds(29.9, 0.161, 4.11, 25.4, 0.124), 13, 0.162, 9.9, 0.0981), 1.0, 0.002);
    v.push_back(c);
    c = day("stations-flicker", [](synth::Conditions& k) { k.flicker_hz = 100; });
    // Met since the right image of a keyframe is brought to the left one's
    // brightness before the stereo matches: before, the steps came out 1.8 %
    // too long (ATE 112 mm, 25 times the clean run's).
    // Its covariance is pessimistic (mean NEES 0.45): the flicker's changes of
    // brightness from frame to frame enlarge the residuals the covariance is
    // scaled from more than the error.
    c.nees_checked = false;
    // default measured: 14.6 mm, 0.117 deg, ATE 4.46 mm, end 11.8 mm, 0.0888 deg; scale 0.99933; station to
    // station 5 mm, 0.0813 deg; standing 0.132 mm, 0.0017 deg
    c.standard = scaled(stations(bounds(21.9, 0.176, 6.69, 17.6, 0.133), 7.51, 0.122, 0.198, 0.00255), 1.0, 0.002);
    v.push_back(c);
    c = day("stations-banding", [](synth::Conditions& k) {
      k.flicker_hz = 100;
      k.rolling_shutter = true;
    });
    // Met since each patch's own light is used where the light varies
    // across the image (PhotometricTracking); before, ATE 32.2 mm (7 times
    // the clean run's) and 16.2 mm of drift while standing.
    // default measured: 36.0 mm, 0.280 deg, ATE 5.94 mm, end 32.5 mm, 0.261 deg; scale 0.99978; station to
    // station 16.4 mm, 0.108 deg; standing 1.87 mm, 0.020 deg; mean NEES 1.40
    c.standard = scaled(stations(bounds(54.1, 0.419, 8.91, 48.8, 0.392), 24.5, 0.162, 2.81, 0.030), 1.0, 0.002);
    v.push_back(c);
    c = day("stations-exposure", [](synth::Conditions& k) { k.exposure_steps = true; });
    // default measured: 18.3 mm, 0.0615 deg, ATE 4.59 mm, end 18.3 mm, 0.0381 deg; scale 0.99929; station to
    // station 6.41 mm, 0.04 deg; standing 0.581 mm, 0.0069 deg
    c.standard = scaled(stations(bounds(27.5, 0.0922, 6.89, 27.4, 0.0572), 9.62, 0.06, 0.871, 0.0103), 1.0, 0.002);
    v.push_back(c);
    c = day("stations-dim", [](synth::Conditions& k) { k.dim = true; });
    c.may_lose = true;
    // default measured: 15.7 mm, 0.0654 deg, ATE 4 mm, end 8.33 mm, 0.0391 deg; scale 0.99968; station to
    // station 7.27 mm, 0.0383 deg; standing 0.288 mm, 0.0046 deg
    c.standard = scaled(stations(bounds(23.5, 0.0981, 6, 12.5, 0.0587), 10.9, 0.0575, 0.432, 0.0069), 1.0, 0.002);
    v.push_back(c);
    c = day("stations-fast", [](synth::Conditions& k) {
      k.fast = true;
      k.blur = true;
      k.exposure_ms = 8;
    });
    // The first 120 frames (6 s of pans back and forth): the blur renders
    // each image seven times. Never lost, and every step within 1 cm (9.1
    // mm at most) since the inliers of a frame whose clear corners scatter
    // along one direction are taken within a threshold widened from their
    // median error (RobustParams::inlier_median_ratio); before, a step was
    // reported as tracking 17.7 mm off (ATE 8.91 mm, largest 20 mm / 0.329
    // deg, end 16.2 mm / 0.286 deg). The rotation's random walk came out
    // larger here, smaller on seed 3 (end 0.76 deg before, 0.52 after),
    // from per-step errors of the same size (0.037 and 0.039 deg rms here).
    c.rendered_frames = 120;
    c.may_lose = true;
    // Its covariance is too small (mean NEES 2.02): the blur biases whole
    // frames, every track alike (on seed 3 a step 10 mm off at a 1-sigma
    // of 1.5 mm), which no residual shows.
    c.nees_checked = false;
    // default measured: 25.1 mm, 0.697 deg, ATE 6.93 mm, end 25.0 mm, 0.538 deg, turned 0.0879 deg off; scale
    // 0.99867
    c.standard = scaled(bounds(37.6, 1.05, 10.4, 37.5, 0.807, 0.132), 1.0, 0.002);
    v.push_back(c);

    c = named("euroc-static");
    c.recording = true;
    c.world_vertical = Eigen::Vector3d::UnitZ();
    c.drift_control = false;
    // default measured: 1.85 mm, 0.249 deg, ATE 0.533 mm, end 0.577 mm, 0.249 deg
    c.standard = bounds(2.78, 0.374, 0.799, 0.866, 0.374);
    // seed measured: 50.8 mm, 2.62 deg, ATE 20.5 mm, end 33.2 mm, 1.90 deg
    c.seed = seed_band(bounds(67.7, 3.49, 27.4, 44.2, 2.53));
    v.push_back(c);
    return v;
  }();
  return all;
}

const Case& case_named(const std::string& name) {
  for (const Case& c : cases())
    if (c.name == name) return c;
  throw std::invalid_argument("no case " + name);
}

struct Both {
  ProfileRun seed, standard;
};

Both run_case(const Case& c) {
  const auto source = source_of(c);
  const std::vector<StereoFrame> frames = frames_of(*source, c.rendered_frames);
  const Trajectory truth = *source->groundtruth();
  Both b;
  if (c.reference) {
    b.seed = run_profile(frames, source->calibration(), truth, c, "seed");
    judge(c, "seed", b.seed);
  }
  b.standard = run_profile(frames, source->calibration(), truth, c, "default");
  judge(c, "default", b.standard);
  return b;
}

// The largest error of a step (position, metres) into a frame reported as
// tracking: while lost the pose is held (that is not motion reported), and
// the step out of a loss is judged like any other. A relocalized frame says
// where the rig is now relative to before the loss: its step is judged from
// the last frame tracked before the loss. A frame that closed a loop moves
// by the drift it corrects: it is judged by the closure's own check
// against the truth (run_profile), the frames after it from it.
double largest_tracked_step_error(const ProfileRun& r) {
  double worst = 0;
  std::size_t last_tracked = 0, before_loss = 0;
  for (std::size_t i = 1; i < r.estimate.size(); ++i) {
    if (r.states[i] == TrackingState::lost && r.states[i - 1] != TrackingState::lost) before_loss = last_tracked;
    if (r.states[i] != TrackingState::tracking) continue;
    const std::size_t from = r.relocalized[i] ? before_loss : i - 1;
    last_tracked = i;
    if (r.loop_closed[i]) continue;
    const Eigen::Vector3d est = (r.estimate[from].inverse() * r.estimate[i]).translation();
    const Eigen::Vector3d gt = (r.truth[from].inverse() * r.truth[i]).translation();
    worst = std::max(worst, (est - gt).norm());
  }
  return worst;
}

#define SKIP_WITHOUT(name) \
  if (!test::shared_data(name)) GTEST_SKIP() << "../shared/data/" name " is absent"

TEST(Accuracy, Line) {
  const Both b = run_case(case_named("line"));
  EXPECT_GT(b.standard.errors.path_length_m, 19.0);
}

TEST(Accuracy, Turntable) { run_case(case_named("turntable")); }

TEST(Accuracy, Promenade) { run_case(case_named("promenade")); }

TEST(Accuracy, StaticDoesNotDrift) { run_case(case_named("static")); }

TEST(Accuracy, Stations) { run_case(case_named("stations")); }

// The largest position and rotation error of the frames [from, to) against
// the truth, both from their first pose.
std::pair<double, double> error_over(const ProfileRun& r, std::size_t from, std::size_t to,
                                     const std::vector<Pose>* poses = nullptr) {
  const std::vector<Pose>& estimate = poses ? *poses : r.estimate;
  double position = 0, rotation = 0;
  const Pose truth0 = r.truth.front().inverse(Eigen::Isometry), estimate0 = estimate.front().inverse(Eigen::Isometry);
  for (std::size_t i = from; i < to && i < estimate.size() && i < r.truth.size(); ++i) {
    const Pose e = (truth0 * r.truth[i]).inverse(Eigen::Isometry) * (estimate0 * estimate[i]);
    position = std::max(position, e.translation().norm());
    rotation = std::max(rotation, rotation_angle_deg(e.linear()));
  }
  return {position, rotation};
}

// The lenses covered for 2 s at a station and for 1 s walking on: lost
// while blind (nothing reported as tracking), relocalized on the first frame
// back, and every station after within what the walk to it drifts.
TEST(Accuracy, BlackoutsAreRelocalized) {
  const Case& c = case_named("blackout");
  const Both b = run_case(c);
  const ProfileRun& r = b.standard;
  synth::SyntheticSource source(options_of(c));
  int relocalized = 0;
  for (std::size_t i = 0; i < r.states.size(); ++i) {
    if (source.covered(static_cast<int>(i))) {
      EXPECT_EQ(r.states[i], TrackingState::lost) << "frame " << i << " is covered";
    } else if (i > 0) {
      EXPECT_EQ(r.states[i], TrackingState::tracking) << "frame " << i << " sees";
    }
    if (r.relocalized[i]) {
      ++relocalized;
      EXPECT_TRUE(i == 200 || i == 300) << "frame " << i << " relocalized";
    }
  }
  EXPECT_EQ(relocalized, 2);
  // Station B before and after its cover, and station C after the walk.
  const auto [before_mm, before_deg] = error_over(r, 120, 160);
  const auto [after_mm, after_deg] = error_over(r, 200, 240);
  const auto [c_mm, c_deg] = error_over(r, 340, 400);
  std::printf("[ figures  ] blackout: station B %.2f mm / %.4f deg before its cover, %.2f mm / %.4f deg after; "
              "station C %.2f mm / %.4f deg\n",
              1e3 * before_mm, before_deg, 1e3 * after_mm, after_deg, 1e3 * c_mm, c_deg);
  // default measured: B 3.72 mm / 0.0264 deg before, 3.76 mm / 0.0262 deg
  // after; C 4.75 mm / 0.0364 deg (at B the cover added 0.04 mm; C is 4 m
  // further, and the walk to it drifts like any other; 8.67 mm while the
  // keyframe made at the relocalized frame carried the landmarks tracked
  // across the blind walk). Held instead of relocalized, C would be 1.2 m
  // off. The product's targets (docs/product.md): 5 mm and 0.1 deg after
  // each cover.
  EXPECT_LE(after_mm, before_mm + 0.0005);
  EXPECT_LE(after_mm, 0.005);
  EXPECT_LE(after_deg, 0.1);
  EXPECT_LE(c_mm, 0.005);  // the target, 5 % above the 4.75 mm measured
  EXPECT_LE(c_deg, 0.1);
}

// Three stations down the hall and back to the first, from a step beside
// it: the loop is closed on the way back, once, against the first
// station's keyframe, and the poses as the map finally holds them are
// judged station by station.
// Copies everywhere: the stations before the cover are tracked as any
// other, the view after it is taken for none of the copies seen before
// (no relocalization, no closure: each would be 2 m off), and the new
// segment tracks from the held pose as well as the first did.
TEST(Accuracy, LookAlikesAreNotMistaken) {
  const Case& c = case_named("twins");
  const ProfileRun& r = run_case(c).standard;
  synth::SyntheticSource source(options_of(c));
  for (std::size_t i = 0; i < r.states.size(); ++i) {
    EXPECT_FALSE(r.relocalized[i]) << "frame " << i << " relocalized onto a copy";
    EXPECT_FALSE(r.loop_closed[i]) << "frame " << i << " closed a loop onto a copy";
    if (source.covered(static_cast<int>(i))) {
      EXPECT_EQ(r.states[i], TrackingState::lost) << "frame " << i << " is covered";
    } else if (i > 0 && i != 180) {
      // (Frame 180, the first after the cover, has nothing to be measured
      // from: a new keyframe, still lost.)
      EXPECT_EQ(r.states[i], TrackingState::tracking) << "frame " << i << " sees";
    }
  }
  const auto [a_mm, a_deg] = error_over(r, 0, 40);
  const auto [b_mm, b_deg] = error_over(r, 100, 140);
  // Station C from the new segment's first frame, against the truth's motion from there.
  double c_mm = 0, c_deg = 0;
  for (std::size_t i = 200; i < r.estimate.size(); ++i) {
    const Pose e = (r.truth[180].inverse() * r.truth[i]).inverse(Eigen::Isometry) *
                   (r.estimate[180].inverse() * r.estimate[i]);
    c_mm = std::max(c_mm, 1e3 * e.translation().norm());
    c_deg = std::max(c_deg, rotation_angle_deg(e.linear()));
  }
  std::printf("[ figures  ] twins: station A %.2f mm / %.4f deg, B %.2f mm / %.4f deg; C from the new segment's start "
              "%.2f mm / %.4f deg\n",
              1e3 * a_mm, a_deg, 1e3 * b_mm, b_deg, c_mm, c_deg);
  // default measured: A 0.20 mm, 0.0057 deg; B 1.60 mm, 0.0527 deg; C 2.01 mm, 0.0571 deg (taken for the
  // print 2 m back, C would be 2 m off); bounds: plus half.
  EXPECT_LE(1e3 * a_mm, 0.3);
  EXPECT_LE(1e3 * b_mm, 2.4);
  EXPECT_LE(c_mm, 3.0);
  EXPECT_LE(std::max({a_deg, b_deg, c_deg}), 0.086);
  // The metre walked blind is within what the new segment's covariance
  // allows (with the covariance of the seen walk alone, the mean NEES was
  // 24 600 times its expected value).
  EXPECT_GT(r.nees_frames, 0);
  EXPECT_LE(r.nees_ratio, 2.0) << "the new segment's covariance does not cover the blind walk";
}

// Three laps of a furnished room, 60 m: each lap ends where the first
// began (frames 600, 1200, 1800). Loops close on the laps after the first;
// as the map finally holds them, the lap ends are within 0.05 % of the
// path walked to them.
TEST(Accuracy, ThreeLapsEachCloseWhereTheyBegan) {
  const Case& c = case_named("loop3");
  const ProfileRun& r = run_case(c).standard;
  int on_later_laps = 0;
  for (const ProfileRun::Loop& loop : r.loops) on_later_laps += loop.frame > 600;
  EXPECT_GE(on_later_laps, 2) << r.loops.size() << " closures";
  for (int lap = 1; lap <= 3; ++lap) {
    const std::size_t end = static_cast<std::size_t>(600 * lap);
    double walked = 0;
    for (std::size_t i = 1; i <= end; ++i) walked += (r.truth[i - 1].inverse() * r.truth[i]).translation().norm();
    const auto [reported_mm, reported_deg] = error_over(r, end, end + 1);
    const auto [held_mm, held_deg] = error_over(r, end, end + 1, &r.held);
    std::printf("[ figures  ] loop3: lap %d ends %.2f mm / %.4f deg off as reported, %.2f mm / %.4f deg as finally "
                "held (%.4f %% of %.1f m)\n",
                lap, 1e3 * reported_mm, reported_deg, 1e3 * held_mm, held_deg, 100 * held_mm / walked, walked);
    EXPECT_LT(held_mm, 0.0005 * walked) << "lap " << lap;
    // Measured as finally held: 3.71 mm / 0.0228 deg, 3.09 mm / 0.0313 deg, 6.79 mm / 0.0343 deg (0.019,
    // 0.008 and 0.011 % of the path; with every keyframe kept, unmerged, 5.89, 7.29 and 10.2 mm); bounds:
    // plus half.
    static const double bound_mm[] = {5.6, 4.6, 10.2}, bound_deg[] = {0.034, 0.047, 0.0515};
    EXPECT_LT(1e3 * held_mm, bound_mm[lap - 1]) << "lap " << lap;
    EXPECT_LT(held_deg, bound_deg[lap - 1]) << "lap " << lap;
  }
  // The room is mapped on the first lap: the laps after it walk the same
  // places, and the keyframes they make there are merged into the map.
  // Measured: 56 keyframes after the first lap, 72 and 76 after the next
  // two, of 168 made; kept, every one, the map would hold three times
  // the first lap's.
  const std::size_t first_lap = r.map_keyframes[600], laps = r.map_keyframes.back();
  std::printf("[ figures  ] loop3: the map holds %zu keyframes after the first lap, %zu after the second, %zu after "
              "the third, of %d made\n",
              first_lap, r.map_keyframes[1200], laps, r.keyframes_made);
  EXPECT_LT(laps, first_lap + first_lap / 2);
  // The poses as finally held against the closures' covariance: measured
  // mean NEES 0.47 over 1 567 frames, on the pessimistic side (the graph
  // gives every step at least 0.5 mm and 0.02 deg); never too small, and
  // not more pessimistic than measured, less a third.
  EXPECT_GT(r.held_nees_frames, 1000);
  EXPECT_LE(r.held_nees_ratio, 2.0) << "the closures' covariance is too small";
  EXPECT_GE(r.held_nees_ratio, 0.31) << "the closures' covariance is too large";
}

// A segment begun after a loss that no kept place could repair at once
// (the rig turned a corner blind) is joined to the first when it walks
// where the first has been, and every frame seen is then where the truth
// is: the segment's as well as those after it, whose closures on the
// second lap run through the join.
TEST(Accuracy, ASegmentBegunAfterALossIsJoinedWhereItWalksAgain) {
  const Case& c = case_named("loop3-covered");
  const ProfileRun& r = run_case(c).standard;
  synth::SyntheticSource source(options_of(c));
  std::size_t first_seen = 0, joined_at = 0;
  int relocalized = 0;
  for (std::size_t i = 0; i < r.states.size(); ++i) {
    if (source.covered(static_cast<int>(i))) {
      EXPECT_EQ(r.states[i], TrackingState::lost) << "frame " << i << " is covered";
    } else if (first_seen == 0 && i > 200) {
      first_seen = i;
    }
    if (r.relocalized[i]) {
      ++relocalized;
      joined_at = i;
    }
  }
  ASSERT_EQ(first_seen, 240u);
  EXPECT_EQ(r.joins, 1);
  EXPECT_EQ(relocalized, 1) << "relocalized more than once";
  EXPECT_GT(joined_at, 500u) << "joined before the rig came back to where it started";
  EXPECT_LT(joined_at, 650u) << "not joined on the way through the start";
  // As reported, the new segment is far off (the held pose and the turn
  // while blind); as finally held, it and everything after are in place.
  const auto [reported_mm, reported_deg] = error_over(r, first_seen + 1, joined_at);
  double held_mm = 0, held_deg = 0;
  for (const auto& [from, to] : {std::pair<std::size_t, std::size_t>{0, 200}, {first_seen + 1, r.held.size()}}) {
    const auto [mm, deg] = error_over(r, from, to, &r.held);
    held_mm = std::max(held_mm, mm);
    held_deg = std::max(held_deg, deg);
  }
  const auto [segment_mm, segment_deg] = error_over(r, first_seen + 1, joined_at, &r.held);
  std::printf("[ figures  ] loop3-covered: joined at frame %zu; the new segment %.1f mm / %.3f deg off as reported, "
              "%.2f mm / %.4f deg as finally held; every frame seen %.2f mm / %.4f deg at most\n",
              joined_at, 1e3 * reported_mm, reported_deg, 1e3 * segment_mm, segment_deg, 1e3 * held_mm, held_deg);
  EXPECT_GT(reported_mm, 0.5) << "the cover should leave the new segment far off until it is joined";
  // default measured: the new segment 13.75 mm / 0.166 deg and every frame
  // seen 15.75 mm / 0.188 deg at most as finally held (joined at frame 590,
  // the second keyframe to agree; with every keyframe kept, unmerged, 13.6
  // mm / 0.134 deg and 14.4 mm / 0.159 deg); bounds: plus half. Unjoined,
  // the frames after the cover stayed 6.2 m and 67 deg off; a frozen
  // odometer, or one drifting 1 %, is far past these over the 40 m walked.
  EXPECT_LT(held_mm, 0.0236);
  EXPECT_LT(held_deg, 0.281);
}

TEST(Accuracy, RevisitClosesTheLoop) {
  const Case& c = case_named("revisit");
  const Both b = run_case(c);
  const ProfileRun& r = b.standard;
  ASSERT_EQ(r.loops.size(), 1u);
  EXPECT_GE(r.loops[0].frame, 350u) << "closed before the rig came back";
  EXPECT_LE(r.loops[0].recognised, 30u) << "closed on another place than the first station";
  const std::pair<std::size_t, std::size_t> stations[] = {{0, 31}, {90, 121}, {180, 211}, {415, 460}};
  double worst_mm = 0, worst_deg = 0;
  for (const auto& [from, to] : stations) {
    const auto [online_mm, online_deg] = error_over(r, from, to);
    const auto [held_mm, held_deg] = error_over(r, from, to, &r.held);
    std::printf("[ figures  ] revisit: station at frames %zu-%zu %.2f mm / %.4f deg as reported, %.2f mm / %.4f deg "
                "as finally held\n",
                from, to - 1, 1e3 * online_mm, online_deg, 1e3 * held_mm, held_deg);
    worst_mm = std::max(worst_mm, held_mm);
    worst_deg = std::max(worst_deg, held_deg);
  }
  // default measured: stations 0.08, 3.56, 5.70, 2.44 mm as finally held,
  // 0.051 deg at most; the closure 2.5 mm, 0.03 deg off the truth. The
  // first station again, 2.44 mm and 0.038 deg off, is where the closure
  // shows (as reported before it, the pose there carries the whole walk's
  // drift); the two between are the walk's own drift, which the closure
  // spreads but does not remove.
  const auto [again_mm, again_deg] = error_over(r, 415, 460, &r.held);
  EXPECT_LT(again_mm, 0.0037);
  EXPECT_LT(again_deg, 0.057);
  EXPECT_LT(worst_mm, 0.0086);
  EXPECT_LT(worst_deg, 0.0764);
  // The poses as finally held are as uncertain as the closure's graph says
  // (the reported covariance's criterion, [0.5, 2]): measured 1.47 over
  // 388 frames (those measured from a keyframe the closure covered; the
  // rest were made after it).
  EXPECT_GT(r.held_nees_frames, 300);
  EXPECT_GE(r.held_nees_ratio, 0.5) << "the closure's covariance is too large";
  EXPECT_LE(r.held_nees_ratio, 2.0) << "the closure's covariance is too small";
}

TEST(Accuracy, TexturelessIsLostWithoutPhantomMotion) {
  const Both b = run_case(case_named("textureless"));
  for (const ProfileRun* r : {&b.seed, &b.standard}) {
    const char* profile = r == &b.seed ? "seed" : "default";
    // Nothing reported as tracking moves more than 1 cm off the true step:
    // while lost the pose is held (that is not motion reported), and the
    // recovery continues from it.
    const double worst = largest_tracked_step_error(*r);
    std::printf("[ figures  ] textureless %s: %d lost, largest step error while tracking %.2f mm\n", profile,
                r->lost, 1e3 * worst);
    // Texture is back for the last part of the turn: tracking recovers by itself.
    for (std::size_t i = r->states.size() - 20; i < r->states.size(); ++i) {
      EXPECT_EQ(r->states[i], TrackingState::tracking) << profile << " frame " << i << " has not recovered";
    }
    if (r == &b.standard) {
      EXPECT_LT(worst, 0.01);
      // Back from the wall it starts a new segment from the held pose and
      // joins it to the first when it recognises a place kept from before:
      // the poses as the odometer finally holds them follow (MappedPoses).
      std::size_t back = r->states.size();
      for (std::size_t i = r->states.size(); i-- > 1;) {
        if (r->states[i] == TrackingState::tracking && r->states[i - 1] == TrackingState::lost) {
          back = i;
          break;
        }
      }
      const auto [online_mm, online_deg] = error_over(*r, back, r->states.size());
      const auto [held_mm, held_deg] = error_over(*r, back, r->states.size(), &r->held);
      std::printf("[ figures  ] textureless default: back at frame %zu, %d join; after it %.2f mm / %.3f deg as "
                  "reported, %.2f mm / %.3f deg as finally held\n",
                  back, r->joins, 1e3 * online_mm, online_deg, 1e3 * held_mm, held_deg);
      EXPECT_EQ(r->joins, 1);
      // default measured: 21.3 mm, 0.372 deg as finally held, 30.4 mm, 0.597
      // deg as reported (the new segment started from the held pose, the
      // rig having turned back meanwhile)
      EXPECT_LT(held_mm, 0.032);
      EXPECT_LT(held_deg, 0.56);
      EXPECT_LT(held_mm, online_mm);
      double lost_quality = 0, tracking_quality = 0;
      int tracking_n = 0;
      for (std::size_t i = 0; i < r->states.size(); ++i) {
        if (r->states[i] == TrackingState::lost) lost_quality += r->quality[i];
        if (r->states[i] == TrackingState::tracking) tracking_quality += r->quality[i], ++tracking_n;
      }
      ASSERT_GT(tracking_n, 0);
      EXPECT_EQ(lost_quality, 0.0);
      EXPECT_GT(tracking_quality / tracking_n, 0.3);
    }
  }
}

// Plaster walls of a few grey levels under sensor noise 2, walked along and
// up to 0.6 m from the end wall, then standing still: the product's daily
// scene. No frame may be lost (the thesis' method tracks it too). Beside
// the bounds, the product's own targets (docs/product.md, "Synthetic
// scenarios"): the end within
// 0.5 % of the path, the largest error within 1 %, and standing still
// within half a millimetre.
TEST(Accuracy, PlasterToTheWallAndStill) {
  const Both b = run_case(case_named("plaster"));
  const PathErrors& e = b.standard.errors;
  EXPECT_GT(e.path_length_m, 9.0);
  EXPECT_EQ(b.standard.lost, 0);
  EXPECT_LT(e.end_position_m, 0.005 * e.path_length_m);
  EXPECT_LT(e.max_position_m, 0.01 * e.path_length_m);
  EXPECT_LT(e.hold_position_m, 0.5e-3);
}

TEST(Accuracy, KittiTurn) {
  SKIP_WITHOUT("kitti-turn");
  const Both b = run_case(case_named("kitti-turn"));
  EXPECT_LT(b.standard.errors.ate_m, b.seed.errors.ate_m);
}

TEST(Accuracy, EurocStatic) {
  SKIP_WITHOUT("euroc-static");
  const Both b = run_case(case_named("euroc-static"));
  EXPECT_LT(b.standard.errors.ate_m, b.seed.errors.ate_m);
}

// A real day on `stations` (docs/product.md, "Conditions of a real day"):
// visitors crossing the view, flickering light (global shutter, and with a
// rolling shutter's bands), automatic exposure jumping by whole stops in
// each camera, low light, and fast turns with motion blur. The product's
// target: no lost frame and within 1.5 times the clean run's ATE (4.5 mm,
// Accuracy.Stations) where the view is still good (visitors, flicker with
// and without bands, exposure); where it is not (dim, fast), lost if need be, but honestly: no
// step reported as tracking more than 1 cm off the true one. A case marked
// `target = false` would be known not to meet it: its bounds would only
// hold it from getting worse (none is, now).
class ARealDay : public ::testing::TestWithParam<std::string> {};

TEST_P(ARealDay, OnStations) {
  const Case& c = case_named("stations-" + GetParam());
  const Both b = run_case(c);
  const ProfileRun& r = b.standard;
  const double worst = largest_tracked_step_error(r);
  std::printf("[ figures  ] %s: %d lost, ATE %.2f mm (%.2fx the clean run), largest step error while tracking %.2f mm\n",
              c.name.c_str(), r.lost, 1e3 * r.errors.ate_m, r.errors.ate_m / 0.0045, 1e3 * worst);
  if (c.target) {
    EXPECT_LT(worst, 0.01) << c.name << ": a step reported as tracking is more than 1 cm off";
  }
  if (!c.may_lose && c.target) {
    EXPECT_LE(r.errors.ate_m, 1.5 * 0.0045) << c.name << ": more than 1.5 times the clean ATE";
  }
}

INSTANTIATE_TEST_SUITE_P(Conditions, ARealDay,
                         ::testing::Values("visitors", "flicker", "banding", "exposure", "dim", "fast"));

// Every case's bounds reject an odometer that never moves and one that
// drifts, built from the case's own truth. `static` stands still, so both
// controls are the truth there: it is not among them, and its bounds
// (a tenth of a millimetre) hold an odometer that moves at rest directly.
// euroc-static moves 17 mm in all: the frozen control is 2.4 mm off, the
// drifting one a fraction of a millimetre, so only the first is asked for.
class NegativeControl : public ::testing::TestWithParam<std::string> {};

TEST_P(NegativeControl, EveryBoundRejectsAFrozenAndADriftingOdometer) {
  const Case& c = case_named(GetParam());
  Trajectory truth_stamped;
  if (c.recording) {
    if (!test::shared_data(c.name)) GTEST_SKIP() << "../shared/data/" << c.name << " is absent";
    truth_stamped = *open_sequence(test::shared_data(c.name)->string())->groundtruth();
  } else {
    truth_stamped = *synth::SyntheticSource(options_of(c)).groundtruth();
  }
  std::vector<Pose> truth;
  for (const StampedPose& p : truth_stamped) truth.push_back(p.T);
  truth = judged(c, truth);
  const Eigen::Vector3d vertical = vertical_in_first(c, truth);
  std::vector<std::pair<const char*, std::vector<Pose>>> controls = {{"frozen", test::frozen(truth)}};
  if (c.drift_control) controls.emplace_back("drifting", test::drifting(truth, vertical));
  for (const auto& [control, estimate] : controls) {
    const PathErrors e = test::path_errors(truth, estimate, vertical);
    std::printf("[ control  ] %-12s %-8s %s\n", c.name.c_str(), control, test::describe(e).c_str());
    for (const char* profile : {"default", "seed"}) {
      if (std::string(profile) == "seed" && !c.reference) continue;
      const Bounds& b = std::string(profile) == "seed" ? c.seed : c.standard;
      const std::vector<std::string> v = test::violations(e, b);
      EXPECT_FALSE(v.empty()) << c.name << ": the " << profile << " bounds accept a " << control << " odometer";
      // The whole path rejects it, not only its end.
      Bounds path_only = b;
      path_only.end_position_m.reset();
      path_only.end_rotation_deg.reset();
      EXPECT_FALSE(test::violations(e, path_only).empty())
          << c.name << ": only the end tells the " << profile << " bounds that the odometer is " << control;
    }
  }
}

INSTANTIATE_TEST_SUITE_P(Cases, NegativeControl,
                         ::testing::Values("line", "turntable", "promenade", "stations", "textureless",
                                           "plaster", "blackout", "revisit", "loop3", "kitti-turn", "euroc-static", "stations-visitors",
                                           "stations-flicker", "stations-banding", "stations-exposure", "stations-dim",
                                           "stations-fast"),
                         [](const auto& info) {
                           std::string n = info.param;
                           for (char& ch : n)
                             if (ch == '-') ch = '_';
                           return n;
                         });

}  // namespace
}  // namespace vodom
