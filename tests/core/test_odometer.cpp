// Both odometers on degenerate input (black frames, missing and mismatched
// images, noise), on a gap in the stream and on a reset of the origin: the
// pose stays finite, the state says what happened, and what is reported as
// motion is the true motion.
#include <gtest/gtest.h>

#include <algorithm>
#include <cstdio>
#include <map>
#include <opencv2/imgproc.hpp>

#include "core/metrics.h"
#include "core/profile.h"
#include "drivers/synthetic.h"
#include "tests/support/test_support.h"

namespace vodom {
namespace {

StereoFrame frame_of(std::int64_t i, cv::Mat left, cv::Mat right) {
  StereoFrame f;
  f.index = i;
  f.t_ns = i * 50'000'000;
  f.t_ns_right = f.t_ns;
  f.left = std::move(left);
  f.right = std::move(right);
  return f;
}

// Position and angle between two poses.
double distance_m(const Pose& a, const Pose& b) { return (a.translation() - b.translation()).norm(); }
double angle_deg(const Pose& a, const Pose& b) { return rotation_angle_deg((a.inverse() * b).rotation()); }

// How close each method is expected to come at 320x256 (measured here, with
// a margin): the thesis' frame-to-frame method random-walks by a few
// millimetres a frame and errs by several per cent of the distance.
struct Tolerance {
  double still_m, still_deg;  // standing, over a few frames
  double step_m, step_deg;    // one step of ~0.1 m
  double drift_share;         // of the distance walked, over a dozen steps
  double drift_deg;
};

class EveryOdometer : public ::testing::TestWithParam<std::string> {
 protected:
  std::unique_ptr<Odometer> make(const StereoCalibration& calibration) const {
    return make_odometer(calibration, profile_named(GetParam()));
  }
  Tolerance tolerance() const {
    if (GetParam() == "seed") return {0.012, 0.25, 0.04, 0.3, 0.3, 1.0};
    return {0.002, 0.05, 0.01, 0.1, 0.02, 0.2};
  }
};

TEST_P(EveryOdometer, BlackFramesAreReportedAndThePoseHeld) {
  synth::SyntheticSource source(test::small_options("static", 4));
  const auto odometer = make(source.calibration());
  const cv::Mat black = cv::Mat::zeros(256, 320, CV_8U);
  OdometryResult r = odometer->process(frame_of(0, black, black));
  EXPECT_EQ(r.state, TrackingState::initializing);
  EXPECT_EQ(r.features, 0);
  for (int i = 1; i < 4; ++i) {
    r = odometer->process(frame_of(i, black, black));
    EXPECT_EQ(r.state, TrackingState::lost);
    EXPECT_NE(r.motion, MotionStatus::ok);
    EXPECT_TRUE(r.T_origin_cam.isApprox(Pose::Identity()));
    EXPECT_EQ(r.quality, 0.0);
  }
  // Texture returns (the rig has not moved): tracking resumes from the held pose.
  for (int i = 0; i < 3; ++i) r = odometer->process(*source.next());
  EXPECT_EQ(r.state, TrackingState::tracking);
  EXPECT_LT(r.T_origin_cam.translation().norm(), tolerance().still_m);
  EXPECT_LT(angle_deg(r.T_origin_cam, Pose::Identity()), tolerance().still_deg);
}

TEST_P(EveryOdometer, MissingMismatchedAndOddImagesDoNotThrow) {
  synth::SyntheticSource source(test::small_options("static", 4));
  const auto odometer = make(source.calibration());
  const auto good = source.next();
  OdometryResult r;
  EXPECT_NO_THROW(r = odometer->process(frame_of(0, cv::Mat(), cv::Mat())));
  EXPECT_EQ(r.state, TrackingState::initializing);
  EXPECT_NO_THROW(odometer->process(frame_of(1, good->left, cv::Mat::zeros(10, 10, CV_8U))));
  EXPECT_NO_THROW(odometer->process(frame_of(2, good->left, cv::Mat())));
  EXPECT_NO_THROW(r = odometer->process(*good));
  EXPECT_TRUE(r.T_origin_cam.matrix().allFinite());
  // 16-bit and colour images are the same scene: tracking, and no motion.
  cv::Mat wide, colour;
  const auto next = source.next();
  next->left.convertTo(wide, CV_16U, 257.0);
  cv::cvtColor(next->right, colour, cv::COLOR_GRAY2BGR);
  EXPECT_NO_THROW(r = odometer->process(frame_of(3, wide, colour)));
  EXPECT_EQ(r.state, TrackingState::tracking);
  EXPECT_LT(r.T_origin_cam.translation().norm(), tolerance().still_m);
  // Another image size: a new start, not a crash.
  synth::SyntheticSource smaller(test::small_options("static", 2, {160, 128}));
  EXPECT_NO_THROW(r = odometer->process(*smaller.next()));
  EXPECT_NE(r.state, TrackingState::tracking);
  EXPECT_TRUE(r.T_origin_cam.matrix().allFinite());
}

TEST_P(EveryOdometer, ResetOriginMakesTheCurrentPoseTheOrigin) {
  synth::SyntheticSource source(test::small_options("line", 200));
  const auto odometer = make(source.calibration());
  for (int i = 0; i < 5; ++i) ASSERT_EQ(odometer->process(*source.next()).state == TrackingState::lost, false);
  EXPECT_GT(odometer->pose().translation().norm(), 0.3);  // four steps of ~0.1 m
  odometer->reset_origin();
  EXPECT_TRUE(odometer->pose().isApprox(Pose::Identity()));
  // The next pose is the true step from frame 4 to 5, in the new origin.
  const OdometryResult r = odometer->process(*source.next());
  EXPECT_EQ(r.state, TrackingState::tracking);
  const Pose truth = source.T_world_rect(4).inverse() * source.T_world_rect(5);
  EXPECT_LT(distance_m(r.T_origin_cam, truth), tolerance().step_m) << r.T_origin_cam.translation().transpose();
  EXPECT_LT(angle_deg(r.T_origin_cam, truth), tolerance().step_deg);
}

TEST_P(EveryOdometer, AGapStartsANewSegmentFromTheHeldPose) {
  synth::SyntheticSource source(test::small_options("line", 200));
  std::unique_ptr<Odometer> odometer = make(source.calibration());
  if (GetParam() == "default") {
    // Without relocalization: the keyframe method would recognise the hall
    // of before the gap (KeyframeOdometer.AfterAGapTheKeptPlaceIsRecognised).
    KeyframeParams params;
    params.relocalization.enabled = false;
    odometer = std::make_unique<KeyframeOdometer>(source.calibration(), params);
  }
  Pose held = Pose::Identity();
  for (int index = 0; index < 45; ++index) {
    auto f = source.next();
    // Frames 20..29 never arrive; frame 30 is the first after the gap.
    if (index >= 20 && index < 30) continue;
    f->discontinuity = index == 30;
    const OdometryResult r = odometer->process(*f);
    if (GetParam() == "default" && index >= 30) {
      // The held pose is the start of the new segment, not where the rig is:
      // the covariance says how far it can have gone while blind (half a
      // second), and the true place lies within it (the normalised error of
      // the position below the 99 % point of chi-square with 3 degrees of
      // freedom, 11.3; with the covariance of the seen walk alone it is in
      // the hundreds of thousands).
      const Pose truth = source.T_world_rect(0).inverse() * source.T_world_rect(index);
      const Eigen::Vector3d error = r.T_origin_cam.linear().transpose() * (truth.translation() - r.T_origin_cam.translation());
      ASSERT_TRUE(r.covariance) << index;
      const Eigen::Matrix3d position = r.covariance->topLeftCorner<3, 3>();
      const double nees = error.dot(position.ldlt().solve(error));
      EXPECT_LT(nees, 11.3) << index << ": " << 1e3 * error.norm() << " mm off, 1-sigma "
                            << 1e3 * std::sqrt(position.trace() / 3.0) << " mm";
      // And no more than that: the reach of the time since the last frame
      // seen (2 m/s and 180°/s, uniformly): 0.55 s at the first frame after
      // the gap, 0.6 s at the next, where the segment begins (a 1-sigma of
      // 0.69 m and 1.09 rad); as it walks on from its keyframe (the first
      // frame after the gap), its uncertain heading carries into the position
      // across the path, in two of the three axes (measured: within 3 mm of
      // that). Plus 1 cm.
      const double walked = (source.T_world_rect(30).inverse() * source.T_world_rect(index)).translation().norm();
      const double blind_s = index == 30 ? 0.55 : 0.6;
      const double reach_m = 2.0 * blind_s / std::sqrt(3.0), reach_rad = M_PI * blind_s / std::sqrt(3.0);
      const double sigma = std::sqrt(position.trace() / 3.0);
      EXPECT_LT(sigma, std::sqrt(reach_m * reach_m + 2.0 / 3.0 * walked * walked * reach_rad * reach_rad) + 0.01) << index;
    } else if (GetParam() == "default" && index > 5) {
      ASSERT_TRUE(r.covariance) << index;
      // Seen all along: measured up to 2.7 mm (the drift model's 0.05 % of
      // the path and the tracking's own); bound plus a half.
      EXPECT_LT(std::sqrt(r.covariance->topLeftCorner<3, 3>().trace() / 3.0), 0.004) << index << ": seen all along";
    }
    if (index < 30) {
      held = r.T_origin_cam;
    } else if (index == 30) {
      EXPECT_TRUE(r.segment_start);
      EXPECT_EQ(r.state, TrackingState::initializing);
      EXPECT_TRUE(r.T_origin_cam.isApprox(held)) << "the pose jumped across the gap";
    } else {
      EXPECT_EQ(r.state, TrackingState::tracking) << index;
      EXPECT_FALSE(r.segment_start);
      // The new segment adds the motion since frame 30 to the held pose.
      const Pose truth = source.T_world_rect(30).inverse() * source.T_world_rect(index);
      const Pose measured = held.inverse() * r.T_origin_cam;
      const double walked = truth.translation().norm();
      EXPECT_LT(distance_m(measured, truth), tolerance().drift_share * walked + tolerance().step_m) << index;
      EXPECT_LT(angle_deg(measured, truth), tolerance().drift_deg) << index;
    }
  }
}

TEST_P(EveryOdometer, IndependentNoiseInTheCamerasIsNeverLargeMotion) {
  // Nothing in one camera is in the other: whatever is matched is chance.
  synth::SyntheticSource source(test::small_options("static", 2));
  const auto odometer = make(source.calibration());
  cv::RNG rng(11);
  OdometryResult r;
  for (int i = 0; i < 10; ++i) {
    cv::Mat left(256, 320, CV_8U), right(256, 320, CV_8U);
    rng.fill(left, cv::RNG::UNIFORM, 0, 256);
    rng.fill(right, cv::RNG::UNIFORM, 0, 256);
    EXPECT_NO_THROW(r = odometer->process(frame_of(i, left, right)));
    EXPECT_TRUE(r.T_origin_cam.matrix().allFinite());
  }
  if (GetParam() == "default") {
    // The keyframe method's checks find no consistent scene: never tracking.
    EXPECT_NE(r.state, TrackingState::tracking);
    EXPECT_LT(r.T_origin_cam.translation().norm(), 1e-9);
  }
}

INSTANTIATE_TEST_SUITE_P(Profiles, EveryOdometer, ::testing::Values("default", "seed"),
                         [](const auto& info) { return info.param; });

TEST(KeyframeOdometer, AStereoWindowWiderThanTheTemporalOneTracks) {
  // The keyframe method's pyramids serve both steps: their border must fit
  // the wider window, whichever step it belongs to.
  synth::SyntheticSource source(test::small_options("line", 200));
  for (const bool stereo_wider : {true, false}) {
    KeyframeParams params;
    (stereo_wider ? params.stereo : params.tracking).window_px = 17;
    KeyframeOdometer odometer(source.calibration(), params);
    source.rewind();
    OdometryResult r;
    for (int i = 0; i < 6; ++i) ASSERT_NO_THROW(r = odometer.process(*source.next())) << "frame " << i;
    EXPECT_EQ(r.state, TrackingState::tracking) << (stereo_wider ? "stereo" : "temporal") << " window wider";
  }
}

// The frames of `line` (a walk of 20 m in 200 frames) with frames
// [gap_from, gap_to) missing; the first after the gap is marked.
std::vector<StereoFrame> with_gap(synth::SyntheticSource& source, int frames, int gap_from, int gap_to) {
  std::vector<StereoFrame> out;
  for (int index = 0; index < frames; ++index) {
    auto f = source.next();
    if (index >= gap_from && index < gap_to) continue;
    f->discontinuity = index == gap_to;
    out.push_back(std::move(*f));
  }
  return out;
}

// After a gap of half a second (1.1 m walked unseen) the keyframe method
// recognises the hall it kept from before the gap: the pose continues from
// the true place, not from the held one, and as well as if it had seen the
// whole walk.
TEST(KeyframeOdometer, AfterAGapTheKeptPlaceIsRecognised) {
  synth::SyntheticSource source(test::small_options("line", 200));
  auto truth_of = [&](std::int64_t index) {
    return source.T_world_rect(0).inverse() * source.T_world_rect(static_cast<double>(index));
  };
  // The same frames without the gap: what the walk itself drifts.
  double seen_m = 0, seen_deg = 0;
  {
    KeyframeOdometer odometer(source.calibration(), KeyframeParams{});
    for (const StereoFrame& f : with_gap(source, 40, 0, 0)) {
      const OdometryResult r = odometer.process(f);
      seen_m = std::max(seen_m, distance_m(r.T_origin_cam, truth_of(f.index)));
      seen_deg = std::max(seen_deg, angle_deg(r.T_origin_cam, truth_of(f.index)));
    }
  }
  source.rewind();
  KeyframeOdometer odometer(source.calibration(), KeyframeParams{});
  Pose held = Pose::Identity();
  double gap_m = 0, gap_deg = 0;
  for (const StereoFrame& f : with_gap(source, 40, 20, 30)) {
    const OdometryResult r = odometer.process(f);
    if (f.index < 20) {
      held = r.T_origin_cam;
      continue;
    }
    EXPECT_EQ(r.state, TrackingState::tracking) << f.index;
    EXPECT_EQ(r.segment, 0) << f.index;
    EXPECT_EQ(r.relocalized, f.index == 30) << f.index;
    if (f.index == 30) {
      EXPECT_TRUE(r.segment_start);
      const Pose walked = truth_of(19).inverse() * truth_of(30);
      EXPECT_NEAR((held.inverse() * r.T_origin_cam).translation().norm(), walked.translation().norm(), 0.02)
          << "the jump";
    }
    gap_m = std::max(gap_m, distance_m(r.T_origin_cam, truth_of(f.index)));
    gap_deg = std::max(gap_deg, angle_deg(r.T_origin_cam, truth_of(f.index)));
  }
  std::printf("[ figures  ] 4 m of line at 320x256: largest error %.2f mm, %.3f deg seen throughout; %.2f mm, %.3f deg "
              "with 1.1 m unseen\n",
              1e3 * seen_m, seen_deg, 1e3 * gap_m, gap_deg);
  // Measured: 11.2 mm, 0.072 deg without the gap; 10.4 mm, 0.096 deg with
  // it (the relocalized frame is measured against a keyframe 1.1 m behind,
  // and the keyframe it makes starts from its own stereo matches; carrying
  // the landmarks tracked across the gap it was 16.4 mm, 0.062 deg; held
  // instead, the pose would be 1.1 m off). Bounds: a half more, in degrees
  // on top of the walk seen throughout.
  EXPECT_LT(gap_m, 0.0156);
  EXPECT_LT(gap_deg, seen_deg + 0.05);
}

// A place is taken only where the rig can have gone while blind: frames
// 1.1 m further down the hall that come 50 ms after the last ones seen are
// recognised (an odometer that may move at any speed takes them), but not
// believed (the default profile starts a new segment from the held pose).
TEST(KeyframeOdometer, APlaceFartherThanTheRigCanHaveGoneIsNotTaken) {
  synth::SyntheticSource source(test::small_options("line", 200));
  std::vector<StereoFrame> frames = with_gap(source, 40, 20, 30);
  for (StereoFrame& f : frames) {
    if (f.index >= 30) f.t_ns -= 10 * 50'000'000;  // as if only 50 ms had passed
  }
  for (const bool any_speed : {true, false}) {
    KeyframeParams params;
    if (any_speed) params.relocalization.max_speed_mps = 1e6;
    KeyframeOdometer odometer(source.calibration(), params);
    bool relocalized = false;
    int segment = 0;
    for (const StereoFrame& f : frames) {
      const OdometryResult r = odometer.process(f);
      relocalized |= r.relocalized;
      segment = r.segment;
    }
    EXPECT_EQ(relocalized, any_speed) << (any_speed ? "at any speed" : "at 2 m/s");
    EXPECT_EQ(segment, any_speed ? 0 : 1) << (any_speed ? "at any speed" : "at 2 m/s");
  }
}

// The map of a day: 5 000 keyframes in under 300 MB. Each keyframe keeps,
// once it has given up its images, its pose and the place data of at most
// 300 features (descriptors, stereo observations and points, patches),
// measured here at 640x512 (keyframes of up to 512 features; measured 46.5
// kB a keyframe, 227 MB for 5 000).
TEST(KeyframeOdometer, TheMapOfADayFitsItsMemory) {
  synth::SyntheticSource source(test::small_options("line", 40, {640, 512}));
  KeyframeParams params;
  params.relocalization.keyframes = 0;  // none keeps its images: every one as a day's map holds it
  KeyframeOdometer odometer(source.calibration(), params);
  int features = 0;
  while (auto f = source.next()) {
    const OdometryResult r = odometer.process(*f);
    if (r.keyframe) features = std::max(features, r.features);
  }
  ASSERT_GE(odometer.map_keyframes(), 3u);
  const double per_keyframe = static_cast<double>(odometer.map_bytes()) / static_cast<double>(odometer.map_keyframes());
  std::printf("[ figures  ] map: %zu keyframes (up to %d features), %.1f kB each: %.0f MB for 5 000\n",
              odometer.map_keyframes(), features, per_keyframe / 1024.0, 5000.0 * per_keyframe / (1024.0 * 1024.0));
  EXPECT_GT(features, params.relocalization.place_features) << "too few features to tell";
  EXPECT_LT(5000.0 * per_keyframe, 300.0 * 1024 * 1024);
}

// A place walked over and over is merged into the map it first made: the
// first 80 frames of `stations` forth and back, ten passes (as vodomd's soak
// replays them, there at 640x512 and with a camera pulled out). Each pass
// makes keyframes; the map keeps few of the later passes' (measured below).
TEST(KeyframeOdometer, AWalkForthAndBackAgainAndAgainIsMergedIntoTheMap) {
  synth::SyntheticSource source(test::small_options("stations", 80));
  std::vector<StereoFrame> frames;
  while (auto f = source.next()) frames.push_back(std::move(*f));
  ASSERT_EQ(frames.size(), 80u);
  KeyframeOdometer odometer(source.calibration(), std::get<KeyframeParams>(profile_named("default").params));
  const std::int64_t dt = frames[1].t_ns - frames[0].t_ns;
  const int n = static_cast<int>(frames.size());
  std::vector<std::size_t> map_after, closures_after;
  int made = 0, lost = 0, closed = 0;
  std::int64_t k = 0;
  for (int pass = 0; pass < 10; ++pass) {
    for (int j = 0; j + 1 < n; ++j) {
      StereoFrame f = frames[static_cast<std::size_t>(pass % 2 == 0 ? j : n - 1 - j)];
      f.index = k;
      f.t_ns = f.t_ns_right = frames[0].t_ns + k * dt;
      ++k;
      const OdometryResult r = odometer.process(f);
      made += r.keyframe;
      lost += r.state == TrackingState::lost;
      closed += r.loop_closed;
    }
    map_after.push_back(odometer.map_keyframes());
    closures_after.push_back(odometer.map_closures());
  }
  std::printf("[ figures  ] forth and back: the map holds");
  for (const std::size_t m : map_after) std::printf(" %zu", m);
  std::printf(" keyframes after each pass, of %d made; closures", made);
  for (const std::size_t c : closures_after) std::printf(" %zu", c);
  std::printf(", of %d closed\n", closed);
  EXPECT_EQ(lost, 0);
  EXPECT_GT(made, 0);
  // Measured at 320x256: 23 38 41 42 43 44 45 46 47 48 after the passes, of
  // 172 made (its 30 closures are all on pairs of their own, all kept). The third to the tenth pass keep 7 of some 100 (one a pass:
  // what is left unmerged is not found yet); the bound is that plus a half.
  // Without merging the map holds all it made.
  ASSERT_EQ(map_after.size(), 10u);
  EXPECT_LE(map_after[9], map_after[2] + 11);
  EXPECT_GT(static_cast<std::size_t>(made), 3 * map_after[9]);
}

// Something dark or bright close to the rig (a visitor's coat, a lamp)
// covers a fifth of the view for a frame, in both cameras: the mean grey
// level of the images moves by a fifth, the light on the rest of the scene
// not at all. The frame is brought to the keyframe's brightness by its
// features' own gain, and the rest of the view tracks as before. By the
// images' means alone (`local_light` none) the frame is lost.
TEST(KeyframeOdometer, ADarkOrBrightCoverOverPartOfTheViewIsNoChangeOfLight) {
  for (const double cover : {0.0, 255.0}) {
    for (const bool local : {true, false}) {
      synth::SyntheticSource source(test::small_options("static", 8));
      KeyframeParams params;
      if (!local) params.local_light.reset();
      KeyframeOdometer odometer(source.calibration(), params);
      std::vector<OdometryResult> r;
      while (auto f = source.next()) {
        if (r.size() == 4) {
          for (cv::Mat* image : {&f->left, &f->right}) {
            *image = image->clone();
            (*image)(cv::Rect(0, 0, image->cols / 5, image->rows)).setTo(cover);
          }
        }
        r.push_back(odometer.process(*f));
      }
      ASSERT_EQ(r.size(), 8u);
      std::printf("[ figures  ] cover %.0f, %s: inliers %d before, %d covered (%s), %d after\n", cover,
                  local ? "features' gain" : "means alone", r[3].inliers, r[4].inliers, to_string(r[4].state),
                  r[5].inliers);
      if (local) {
        for (std::size_t i = 1; i < r.size(); ++i) {
          EXPECT_EQ(r[i].state, TrackingState::tracking) << "cover " << cover << ", frame " << i;
          EXPECT_FALSE(r[i].keyframe) << "cover " << cover << ", frame " << i << ": the rig stands still";
        }
        // Those under the cover and at its edge are lost (measured: a
        // quarter under black, a third under white); the rest hold.
        EXPECT_GE(r[4].inliers, 0.6 * r[3].inliers) << "cover " << cover;
        EXPECT_LT(r[4].inliers, 0.9 * r[3].inliers) << "cover " << cover << ": the cover hides too little to tell";
      } else {
        EXPECT_LT(r[4].inliers, 0.5 * r[3].inliers) << "cover " << cover << ": the control tells nothing";
      }
    }
  }
}


// A rig knocked after its calibration: the right camera turned by a tenth
// of a degree and a half. A turn about its x axis shifts its rows by f times
// the angle, about its optical axis tilts them across the image; a turn
// about its vertical axis shifts the matches along the rows and leaves the
// rows as they were. The odometer measures the rows from its keyframes'
// stereo matches.
TEST(KeyframeOdometer, TheRowsOfAKnockedRigAreMeasured) {
  struct Knock {
    const char* name;
    cv::Vec3d deg;
  };
  for (const Knock& k : {Knock{"none", {0, 0, 0}}, Knock{"about x", {0.15, 0, 0}}, Knock{"about z", {0, 0, 0.15}},
                         Knock{"about y", {0, 0.15, 0}}}) {
    synth::SynthOptions o = test::small_options("line", 12);
    o.rig.misalign_deg = k.deg;
    synth::SyntheticSource source(o);
    const double f = source.calibration().focal_px();
    const double turn = 0.15 * M_PI / 180.0;
    KeyframeOdometer odometer(source.calibration(), KeyframeParams{});
    std::optional<RowAgreement> rows;
    while (auto frame = source.next()) {
      const OdometryResult r = odometer.process(*frame);
      ASSERT_TRUE(r.rows) << k.name << ", frame " << frame->index << ": from the first keyframe on";
      rows = r.rows;
    }
    std::printf("[ figures  ] knocked %s: %d matches; offset %.3f px, up to %.3f px at the corners, per px %.5f "
                "across, %.5f down, spread %.3f px\n",
                k.name, rows->matches, rows->offset_px, rows->worst_px, rows->per_px_x, rows->per_px_y,
                rows->spread_px);
    // Measured: none 0.02 px at the corners; about x 0.507 px (f times the
    // angle: 0.508), 0.62 at the corners; about z 0.00286 px per px across
    // (the angle: 0.00262), 0.018 px at the centre; about y 0.06 px at the
    // corners. Bounds: the measured plus 0.03-0.05 px, or the geometry's
    // figure within 0.05 px or 0.0005 px per px.
    const std::string name = k.name;
    if (name == "none" || name == "about y") {
      EXPECT_LT(rows->worst_px, name == "none" ? 0.05 : 0.1) << name;
      EXPECT_FALSE(rows_disagree(*rows)) << name;
    } else if (name == "about x") {
      EXPECT_NEAR(rows->offset_px, f * turn, 0.05);
      EXPECT_TRUE(rows_disagree(*rows));
    } else {
      EXPECT_NEAR(std::abs(rows->per_px_x), turn, 0.0005);
      EXPECT_LT(std::abs(rows->offset_px), 0.05);
    }
    EXPECT_GT(rows->matches, 1000) << name;
  }
}

// vodomd answers with a frame's pose as soon as it is tracked and does the
// keyframe's own work after (Odometer::track, finish): the odometer ends up
// exactly where `process` takes it, and the result `finish` gives is the
// one `process` gives. Over 4 m of `line` with a gap, so that a
// relocalized frame is among them.
TEST(KeyframeOdometer, ThePoseFirstAndTheKeyframeWorkAfterIsProcessInTwoSteps) {
  synth::SyntheticSource source(test::small_options("line", 200));
  const std::vector<StereoFrame> frames = with_gap(source, 40, 20, 30);
  KeyframeOdometer whole(source.calibration(), KeyframeParams{});
  KeyframeOdometer stepwise(source.calibration(), KeyframeParams{});
  // Never asked to finish: the work is done when the next frame comes.
  KeyframeOdometer unfinished(source.calibration(), KeyframeParams{});
  int keyframes = 0, relocalized = 0;
  for (const StereoFrame& f : frames) {
    const OdometryResult a = whole.process(f);
    const OdometryResult tracked = stepwise.track(f);
    const std::optional<OdometryResult> finished = stepwise.finish();
    EXPECT_FALSE(stepwise.finish()) << f.index << ": the work is done once";
    const OdometryResult c = unfinished.track(f);
    EXPECT_EQ(tracked.index, f.index);
    EXPECT_TRUE(c.T_origin_cam.isApprox(tracked.T_origin_cam, 1e-12)) << f.index;
    const OdometryResult& b = finished ? *finished : tracked;
    EXPECT_TRUE(b.T_origin_cam.isApprox(a.T_origin_cam, 1e-12)) << f.index;
    EXPECT_TRUE(b.T_prev_cur.isApprox(a.T_prev_cur, 1e-12)) << f.index;
    EXPECT_EQ(b.state, a.state) << f.index;
    EXPECT_EQ(b.keyframe, a.keyframe) << f.index;
    EXPECT_EQ(b.keyframe_id, a.keyframe_id) << f.index;
    EXPECT_EQ(b.features, a.features) << f.index;
    EXPECT_EQ(b.relocalized, a.relocalized) << f.index;
    EXPECT_EQ(b.loop_closed, a.loop_closed) << f.index;
    EXPECT_TRUE(b.T_kf_cam.isApprox(a.T_kf_cam, 1e-12)) << f.index;
    EXPECT_TRUE(b.T_jump.isApprox(a.T_jump, 1e-12)) << f.index;
    ASSERT_EQ(b.covariance.has_value(), a.covariance.has_value()) << f.index;
    if (a.covariance) {
      EXPECT_TRUE(b.covariance->isApprox(*a.covariance, 1e-12)) << f.index;
    }
    ASSERT_EQ(b.covariance_kf_cam.has_value(), a.covariance_kf_cam.has_value()) << f.index;
    EXPECT_EQ(b.feature_views.size(), a.feature_views.size()) << f.index;
    if (!finished) {
      EXPECT_TRUE(c.T_origin_cam.isApprox(a.T_origin_cam, 1e-12)) << f.index;
      continue;
    }
    // A tracked frame that makes a keyframe: measured from the keyframe
    // before, its pose then moved by the window's adjustment by millimetres.
    ++keyframes;
    relocalized += a.relocalized;
    EXPECT_EQ(tracked.state, TrackingState::tracking) << f.index;
    EXPECT_FALSE(tracked.keyframe) << f.index;
    EXPECT_NE(tracked.keyframe_id, finished->keyframe_id) << f.index;
    EXPECT_EQ(tracked.relocalized, a.relocalized) << f.index;
    // Measured 0.6-2.4 mm on the walk, 6.5 and 5.3 mm on the relocalized
    // frame and the keyframe after it (placed against a keyframe 1.1 m back).
    EXPECT_LT(distance_m(tracked.T_origin_cam, a.T_origin_cam), 0.01) << f.index;
  }
  EXPECT_GE(keyframes, 3);
  EXPECT_EQ(relocalized, 1) << "the frame after the gap is relocalized and makes a keyframe";
  EXPECT_TRUE(unfinished.pose().isApprox(whole.pose(), 1e-12));
}

}  // namespace
}  // namespace vodom

namespace vodom {
namespace {

// The kept keyframes of a map, and nothing else: what MappedPoses asks an
// odometer for.
class KeptOnly : public Odometer {
 public:
  std::map<std::uint64_t, Pose> kept;
  OdometryResult process(const StereoFrame&) override { return {}; }
  void reset_origin() override {}
  void start_from(const Pose&) override {}
  const Pose& pose() const override { return pose_; }
  const StereoCalibration& calibration() const override { return calibration_; }
  std::optional<KeptKeyframe> kept_keyframe(std::uint64_t id) const override {
    const auto it = kept.find(id);
    if (it == kept.end()) return std::nullopt;
    KeptKeyframe k;
    k.T_origin_kf = it->second;
    return k;
  }

 private:
  Pose pose_ = Pose::Identity();
  StereoCalibration calibration_;
};

// A run as reported: the rig walks 0.1 m a frame along x; frames 0-3 of
// segment 0 measured from keyframe 1 (given way in the map), 4-5 lost and
// held, 6-9 a new segment from the held pose, measured from keyframe 2
// (given way) and 3 (kept, moved 1 m by a join). As finally held: the
// first frames where they were, the held ones after them, and the new
// segment's frames with the segment, before its kept keyframe as well as after.
TEST(MappedPoses, FramesWhoseKeyframeGaveWayFollowTheirOwnSegment) {
  auto at = [](double x) {
    Pose p = Pose::Identity();
    p.translation() = Eigen::Vector3d(x, 0, 0);
    return p;
  };
  MappedPoses mapped;
  for (int i = 0; i < 10; ++i) {
    OdometryResult r;
    r.index = i;
    const bool lost = i == 4 || i == 5;
    r.state = lost ? TrackingState::lost : TrackingState::tracking;
    r.segment = i < 6 ? 0 : 1;
    // Held at 0.3 while lost; the new segment goes on from there.
    r.T_origin_cam = at(i < 4 ? 0.1 * i : i < 6 ? 0.3 : 0.3 + 0.1 * (i - 6));
    r.keyframe_id = lost ? 0 : i < 4 ? 1 : i < 8 ? 2 : 3;
    r.T_kf_cam = at(i < 4 ? 0.1 * i : i < 8 ? 0.1 * (i - 6) : 0.1 * (i - 8));
    mapped.add(r);
  }
  KeptOnly odometer;
  // Keyframe 3 (made at frame 8, reported at 0.5) now held 1 m further: the join.
  odometer.kept[3] = at(1.5);
  const std::vector<Pose> held = mapped.poses(odometer);
  ASSERT_EQ(held.size(), 10u);
  const double expected[] = {0.0, 0.1, 0.2, 0.3, 0.3, 0.3, 1.3, 1.4, 1.5, 1.6};
  for (int i = 0; i < 10; ++i) {
    EXPECT_NEAR(held[static_cast<std::size_t>(i)].translation().x(), expected[i], 1e-12) << "frame " << i;
  }
}

}  // namespace
}  // namespace vodom
