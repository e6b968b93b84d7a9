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
  std::vector<double> quality;
  int lost = 0;
  bool all_finite = true;
  PathErrors errors;
  // Of the frames tracked with a covariance: the mean normalised estimation
  // error squared over its expected value (6), and how many frames; 0 frames
  // for a method that gives no covariance.
  double nees_ratio = 0, nees_translation = 0, nees_rotation = 0;  // also of each part alone
  int nees_frames = 0;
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
  bool expect_lost = false;    // a scene that must lose track (the bare wall)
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
  if (c.judged_frames > 0 && poses.size() > static_cast<std::size_t>(c.judged_frames)) {
    poses.resize(static_cast<std::size_t>(c.judged_frames));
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
  std::vector<std::optional<Matrix6>> covariances;
  for (const StereoFrame& frame : frames) {
    const OdometryResult result = odometer->process(frame);
    covariances.push_back(result.state == TrackingState::tracking ? result.covariance : std::nullopt);
    r.lost += result.state == TrackingState::lost;
    r.states.push_back(result.state);
    r.quality.push_back(result.quality);
    r.all_finite &= result.T_origin_cam.matrix().allFinite();
    trajectory.push_back({result.t_ns, result.T_origin_cam});
  }
  // Interpolated between ground truth samples up to 60 ms apart: EuRoC's
  // re-processed ground truth comes at 20 Hz, beside the images' stamps.
  const Association a = associate_by_time(truth, trajectory, 60'000'000);
  EXPECT_EQ(a.dropped, 0) << c.name << " " << profile << ": poses without ground truth";
  r.estimate = a.estimate;
  r.truth = a.groundtruth;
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
  return r;
}

std::vector<StereoFrame> frames_of(FrameSource& source) {
  std::vector<StereoFrame> frames;
  while (auto f = source.next()) frames.push_back(std::move(*f));
  return frames;
}

std::unique_ptr<FrameSource> source_of(const Case& c) {
  if (c.recording) return open_sequence(test::shared_data(c.name)->string());
  return std::make_unique<synth::SyntheticSource>(test::small_options(c.name, 0, {640, 512}));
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
  ::testing::Test::RecordProperty(profile + "_max_position_mm", std::to_string(1e3 * r.errors.max_position_m));
  ::testing::Test::RecordProperty(profile + "_ate_mm", std::to_string(1e3 * r.errors.ate_m));
  EXPECT_TRUE(r.all_finite) << profile;
  // The reported covariance is honest where the rendered truth is exact:
  // the normalised estimation error squared averages within [0.5, 2] of its
  // expected value (the criterion; measured 0.51 turntable, 0.53 line,
  // 0.83 stations, 0.95 static, 0.98 promenade, 1.30 plaster, 1.41 the bare
  // wall's tracked frames). Not on the recordings: there the error is
  // dominated by what the model does not know (README, uncertainty).
  if (profile == "default" && !c.recording) {
    EXPECT_GT(r.nees_frames, 0) << c.name << ": no covariance";
    EXPECT_GE(r.nees_ratio, 0.5) << c.name << ": the covariance is too large";
    EXPECT_LE(r.nees_ratio, 2.0) << c.name << ": the covariance is too small";
  }
  for (const std::string& v : test::violations(r.errors, bounds)) ADD_FAILURE() << c.name << " " << profile << ": " << v;
  if (c.expect_lost) {
    EXPECT_GT(r.lost, 0) << c.name << " " << profile << ": a bare wall filling the view must be reported";
  } else {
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
    // default measured: 16.3 mm, 0.062 deg, ATE 3.5 mm, end 16.1 mm, 0.041 deg; scale 0.99966
    c.standard = scaled(bounds(25, 0.093, 5.3, 25, 0.062), 1.0, 0.002);
    // seed measured: 805 mm, 1.79 deg, ATE 230 mm, end 805 mm, 1.76 deg; scale 1.04107
    c.seed = scaled(seed_band(bounds(1074, 2.39, 306, 1074, 2.35)), 1.04107, 0.004);
    v.push_back(c);

    c = named("turntable");
    // default measured: 4.5 mm, 0.129 deg, ATE 1.52 mm, end 3.5 mm, 0.127 deg, turned 0.083 deg off;
    // scale 0.99711
    c.standard = scaled(bounds(6.8, 0.19, 2.3, 5.3, 0.19, 0.125), 1.0, 0.0043);
    // seed measured: 73.6 mm, 2.87 deg, ATE 28.8 mm, end 24.3 mm, 2.78 deg, turned 2.75 deg off (362.75);
    // scale 1.08867
    c.seed = scaled(seed_band(bounds(98, 3.83, 38.4, 32.4, 3.71, 3.67)), 1.08867, 0.004);
    v.push_back(c);

    c = named("promenade");
    // default measured: 23.3 mm, 0.393 deg, ATE 6.6 mm, end 23.0 mm, 0.381 deg, turned 0.068 deg off;
    // scale 0.99917
    c.standard = scaled(bounds(35, 0.59, 10, 35, 0.57, 0.10), 1.0, 0.002);
    // seed measured: 671 mm, 7.14 deg, ATE 126 mm, end 670 mm, 7.14 deg, turned 7.19 deg off; scale 1.00373
    c.seed = scaled(seed_band(bounds(895, 9.52, 168.5, 893, 9.52, 9.59)), 1.00373, 0.004);
    v.push_back(c);

    c = named("static");
    // default measured: 0.074 mm, 0.0021 deg, ATE 0.020 mm, end 0.039 mm, 0.0010 deg
    c.standard = bounds(0.11, 0.0032, 0.030, 0.059, 0.0015);
    // seed measured: 3.42 mm, 0.087 deg, ATE 1.25 mm, end 2.61 mm, 0.066 deg
    c.seed = seed_band(bounds(4.55, 0.116, 1.66, 3.48, 0.0877));
    v.push_back(c);

    c = named("stations");
    // default measured: 17.5 mm, 0.065 deg, ATE 4.5 mm, end 13.2 mm, 0.051 deg; scale 0.99964;
    // station to station 9.8 mm, 0.044 deg; standing 0.37 mm, 0.0019 deg
    c.standard = scaled(stations(bounds(26, 0.098, 6.7, 20, 0.077), 15, 0.066, 0.56, 0.0029), 1.0, 0.002);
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
    // default measured: 6.60 mm, 0.120 deg, ATE 1.97 mm, end 6.60 mm, 0.120 deg, turned 0.099 deg off;
    // scale 0.99731
    c.standard = scaled(bounds(9.9, 0.18, 2.95, 9.9, 0.18, 0.15), 1.0, 0.004);
    // seed measured: 161 mm, 2.88 deg, ATE 24.5 mm, end 155 mm, 2.78 deg, turned 1.62 deg off; scale 1.00548
    c.seed = scaled(seed_band(bounds(214, 3.84, 32.7, 206.6, 3.71, 2.15)), 1.00548, 0.004);
    v.push_back(c);

    c = named("plaster");
    // One station, at the end: standing there is judged, no step between stations.
    // default measured: 43.2 mm, 1.29 deg, ATE 15.2 mm, end 30.5 mm, 1.21 deg, turned 1.20 deg off;
    // scale 1.00296; standing 0.45 mm, 0.044 deg
    c.standard = scaled(standing(bounds(64.7, 1.94, 22.7, 45.7, 1.81, 1.80), 0.67, 0.066), 1.0, 0.0044);
    // seed measured: 317 mm, 6.72 deg, ATE 110 mm, end 271 mm, 5.91 deg, turned 0.084 deg off;
    // scale 1.02488; standing 27.4 mm, 2.65 deg
    c.seed = scaled(seed_band(standing(bounds(423, 8.96, 146.4, 361.6, 7.88, 0.112), 36.6, 3.53)), 1.02488, 0.004);
    v.push_back(c);

    c = named("kitti-turn");
    c.recording = true;
    // Its ground truth's translation scale disagrees with the images by
    // about 12 % (../shared/data/README.md): position bounds catch a broken
    // odometer, rotation and the angle turned measure this one, and the scale
    // is held where it is measured, not at 1.
    // default measured: 4213 mm, 1.07 deg, ATE 1408 mm, end 4213 mm, 1.07 deg, turned 0.22 deg off;
    // scale 0.91058
    c.standard = scaled(bounds(6300, 1.6, 2110, 6300, 1.6, 0.33), 0.91058, 0.002);
    // seed measured: 22369 mm, 12.8 deg, ATE 6040 mm, end 22369 mm, 12.46 deg, turned 12.49 deg off;
    // scale 1.57491
    c.seed = scaled(seed_band(bounds(29825, 17.07, 8053, 29825, 16.61, 16.65)), 1.57491, 0.004);
    v.push_back(c);

    c = named("euroc-static");
    c.recording = true;
    c.world_vertical = Eigen::Vector3d::UnitZ();
    c.drift_control = false;
    // default measured: 1.83 mm, 0.250 deg, ATE 0.53 mm, end 0.55 mm, 0.250 deg
    c.standard = bounds(2.75, 0.37, 0.80, 0.83, 0.37);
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
  const std::vector<StereoFrame> frames = frames_of(*source);
  const Trajectory truth = *source->groundtruth();
  Both b{run_profile(frames, source->calibration(), truth, c, "seed"),
         run_profile(frames, source->calibration(), truth, c, "default")};
  judge(c, "seed", b.seed);
  judge(c, "default", b.standard);
  return b;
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

TEST(Accuracy, TexturelessIsLostWithoutPhantomMotion) {
  const Both b = run_case(case_named("textureless"));
  for (const ProfileRun* r : {&b.seed, &b.standard}) {
    const char* profile = r == &b.seed ? "seed" : "default";
    // Nothing reported as tracking moves more than 1 cm off the true step:
    // while lost the pose is held (that is not motion reported), and the
    // recovery continues from it.
    double worst = 0;
    for (std::size_t i = 1; i < r->estimate.size(); ++i) {
      if (r->states[i] != TrackingState::tracking) continue;
      const Eigen::Vector3d est = (r->estimate[i - 1].inverse() * r->estimate[i]).translation();
      const Eigen::Vector3d gt = (r->truth[i - 1].inverse() * r->truth[i]).translation();
      worst = std::max(worst, (est - gt).norm());
    }
    std::printf("[ figures  ] textureless %s: %d lost, largest step error while tracking %.2f mm\n", profile,
                r->lost, 1e3 * worst);
    // Texture is back for the last part of the turn: tracking recovers by itself.
    for (std::size_t i = r->states.size() - 20; i < r->states.size(); ++i) {
      EXPECT_EQ(r->states[i], TrackingState::tracking) << profile << " frame " << i << " has not recovered";
    }
    if (r == &b.standard) {
      EXPECT_LT(worst, 0.01);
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
// scene. No frame may be lost (the thesis' method tracks it too).
TEST(Accuracy, PlasterToTheWallAndStill) {
  const Both b = run_case(case_named("plaster"));
  EXPECT_GT(b.standard.errors.path_length_m, 9.0);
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
    truth_stamped = *synth::SyntheticSource(test::small_options(c.name, 0, {640, 512})).groundtruth();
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
                                           "plaster", "kitti-turn", "euroc-static"),
                         [](const auto& info) {
                           std::string n = info.param;
                           for (char& ch : n)
                             if (ch == '-') ch = '_';
                           return n;
                         });

}  // namespace
}  // namespace vodom
