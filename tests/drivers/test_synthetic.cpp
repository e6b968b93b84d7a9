// The renderer: determinism, the written sequence, and geometry that agrees
// with the calibration it writes.
#include <gtest/gtest.h>

#include <cstring>

#include <Eigen/Geometry>

#include <filesystem>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "core/image.h"
#include "core/metrics.h"
#include "drivers/recorded.h"
#include "drivers/synthetic.h"
#include "tests/support/test_support.h"

namespace vodom {
namespace {

TEST(Synthetic, EveryScenarioRendersDeterministically) {
  for (const std::string& name : synth::scenario_names()) {
    synth::SyntheticSource a(test::small_options(name, 5, {160, 128}));
    synth::SyntheticSource b(test::small_options(name, 5, {160, 128}));
    a.next();
    b.next();
    const auto fa = a.next(), fb = b.next();
    ASSERT_TRUE(fa && fb) << name;
    EXPECT_EQ(cv::norm(fa->left, fb->left, cv::NORM_INF), 0.0) << name;
    EXPECT_EQ(fa->left.size(), cv::Size(160, 128));
    EXPECT_EQ(fa->left.type(), CV_8UC1);
    cv::Scalar mean, dev;
    cv::meanStdDev(fa->left, mean, dev);
    EXPECT_GT(mean[0], 20) << name;
    EXPECT_LT(mean[0], 235) << name;
  }
  EXPECT_THROW(synth::make_scenario("nowhere"), std::invalid_argument);
}

TEST(Synthetic, NoiseDependsOnTheSeed) {
  auto o = test::small_options("static", 3, {160, 128});
  synth::SyntheticSource a(o);
  o.seed = 8;
  synth::SyntheticSource b(o);
  const auto fa = a.next(), fb = b.next();
  const double diff = cv::norm(fa->left, fb->left, cv::NORM_L1) / fa->left.total();
  EXPECT_GT(diff, 0.3);  // sensor noise of about one grey level
  EXPECT_LT(diff, 3.0);
}

TEST(Synthetic, RaysAgreeWithTheCalibrationsProjection) {
  // A rendered world point projects, through the written K and distortion,
  // onto the pixel whose ray hit it.
  synth::SyntheticSource source(test::small_options("promenade", 10, {320, 256}));
  const StereoCalibration& c = source.calibration();
  const Pose T = source.scenario().T_world_left(0.0);
  for (const cv::Point2d px : {cv::Point2d(5, 5), cv::Point2d(160, 128), cv::Point2d(310, 250)}) {
    const double z = source.renderer().depth_at(T, px);
    ASSERT_TRUE(std::isfinite(z));
    std::vector<cv::Point2d> undist;
    cv::undistortPoints(std::vector<cv::Point2d>{px}, undist, cv::Mat(c.K_left), c.dist_left, cv::noArray(),
                        cv::noArray(), cv::TermCriteria(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, 60, 1e-14));
    const cv::Point3d p(undist[0].x * z, undist[0].y * z, z);
    std::vector<cv::Point2d> back;
    cv::projectPoints(std::vector<cv::Point3d>{p}, cv::Vec3d(), cv::Vec3d(), cv::Mat(c.K_left), c.dist_left, back);
    EXPECT_LT(cv::norm(back[0] - px), 1e-3);
  }
}

TEST(Synthetic, WritesAReadableSequenceWithGroundTruth) {
  test::TempDir dir;
  synth::SyntheticSource source(test::small_options("line", 6, {160, 128}));
  synth::write_sequence(source, dir.str());
  auto seq = open_sequence(dir.str());
  EXPECT_EQ(seq->size(), 6u);
  ASSERT_TRUE(seq->groundtruth().has_value());
  ASSERT_EQ(seq->groundtruth()->size(), 6u);
  EXPECT_NEAR(seq->calibration().baseline_m(), 0.12, 1e-3);
  EXPECT_EQ(seq->calibration().image_size, cv::Size(160, 128));
  const auto frame = seq->next();
  ASSERT_TRUE(frame.has_value());
  source.rewind();
  const auto original = source.next();
  EXPECT_EQ(cv::norm(frame->left, original->left, cv::NORM_INF), 0.0);
  // Ground truth is the rectified left camera: 20 m over the whole walk.
  const Trajectory gt = *seq->groundtruth();
  EXPECT_NEAR((gt.back().T.translation() - gt.front().T.translation()).norm(), 20.0, 0.1);
  EXPECT_LT((gt.front().T.matrix() - source.T_world_rect(0).matrix()).cwiseAbs().maxCoeff(), 1e-8);
}

TEST(Synthetic, StationsWalkComesToRestAtTheStationPose) {
  // The walk ends where the station's still frames are: the rig slows down
  // into the station, without a jump in position or orientation on arrival.
  synth::SyntheticSource source(test::small_options("stations", 0, {160, 128}));
  const Trajectory gt = *source.groundtruth();
  auto step = [&](std::size_t i) { return gt[i - 1].T.inverse() * gt[i].T; };
  int arrivals = 0;
  for (std::size_t i = 3; i + 1 < gt.size(); ++i) {
    const bool moving_before = step(i).translation().norm() > 1e-9;
    const bool still_after = step(i + 1).translation().norm() < 1e-9 &&
                             rotation_angle_deg(step(i + 1).rotation()) < 1e-6;
    if (!moving_before || !still_after) continue;
    ++arrivals;
    // Decelerating into the station: each of the last steps shorter than the one before.
    for (std::size_t j = i; j > i - 2; --j) {
      EXPECT_LT(step(j).translation().norm(), step(j - 1).translation().norm()) << "frame " << j;
      EXPECT_LE(rotation_angle_deg(step(j).rotation()), rotation_angle_deg(step(j - 1).rotation()) + 1e-9)
          << "frame " << j;
    }
    EXPECT_LT(step(i).translation().norm(), 0.005) << "arrival at frame " << i;
    EXPECT_LT(rotation_angle_deg(step(i).rotation()), 0.02) << "arrival at frame " << i;
  }
  EXPECT_EQ(arrivals, 4);
}

TEST(Synthetic, WeakTexturesHaveAFewGreyLevels) {
  // The plastered hall's walls, seen square on from 1.5 m and from 0.6 m
  // (without sensor noise): the texture's deviation within a patch is a few
  // grey levels, like real plaster, stone and whitewash; nearer, the grain
  // shows and it grows a little.
  synth::SynthOptions o = test::small_options("plaster", 2, {640, 512});
  o.rig.noise_sigma = 0.0;
  o.noise_given = true;
  synth::SyntheticSource source(o);
  const synth::Renderer& renderer = source.renderer();
  auto deviation = [&](const Eigen::Vector3d& position, double yaw, double pitch) {
    Pose T = Pose::Identity();
    T.linear() = (Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitY()) * Eigen::AngleAxisd(pitch, Eigen::Vector3d::UnitX()))
                     .toRotationMatrix();
    T.translation() = position;
    const cv::Mat image = renderer.render_camera(T, false, 1.0, 0, 0.0);
    // The centre of the view (a flat wall: its shading is even): the
    // deviation of all of it, and of what a 15x15 box blur does not keep.
    cv::Mat centre, smooth;
    image(cv::Rect(256, 192, 128, 128)).convertTo(centre, CV_32F);
    cv::blur(centre, smooth, cv::Size(15, 15));
    cv::Scalar mean, dev, fine_mean, fine_dev;
    cv::meanStdDev(centre, mean, dev);
    cv::meanStdDev(centre - smooth, fine_mean, fine_dev);
    return std::make_pair(dev[0], fine_dev[0]);
  };
  struct View {
    const char* what;
    Eigen::Vector3d position;
    double yaw, pitch;
  };
  // The left wall (plaster) is at x = -2.5, the end wall (plaster) at z = 10,
  // the vault (whitewash) at y = -2.2, a stone pillar's face at x = -2.15 (z = 6).
  const View views[] = {{"plaster, left wall, 1.5 m", {-1.0, 0.0, 4.0}, -M_PI / 2, 0.0},
                        {"plaster, end wall, 1.5 m", {-0.5, 0.0, 8.5}, 0.0, 0.0},
                        {"plaster, end wall, 0.6 m", {-0.5, 0.0, 9.4}, 0.0, 0.0},
                        {"whitewash, vault, 1.5 m", {0.0, -0.7, 4.0}, 0.0, M_PI / 2},
                        {"stone, pillar, 1.0 m", {-1.15, 0.0, 6.0}, -M_PI / 2, 0.0}};
  for (const View& v : views) {
    const auto [all, fine] = deviation(v.position, v.yaw, v.pitch);
    std::printf("[ figures  ] %s: texture deviation %.2f grey levels, %.2f of it fine\n", v.what, all, fine);
    EXPECT_GE(all, 3.0) << v.what;
    EXPECT_LE(all, 8.0) << v.what;
    EXPECT_GE(fine, 0.5) << v.what << ": no fine texture at all";
  }
}

TEST(Synthetic, PolishedFloorMirrorsALightThatMovesWithTheViewer) {
  // A highlight is not a mark on the floor: step sideways, and it moves in
  // the image by a different amount than the floor under it.
  synth::SynthOptions o = test::small_options("plaster", 2, {320, 256});
  o.rig.noise_sigma = 0.0;
  o.noise_given = true;
  synth::SyntheticSource source(o);
  auto brightest = [&](double x) {
    Pose T = Pose::Identity();
    // Looking down at the floor, towards the light.
    T.linear() = (Eigen::AngleAxisd(0.6, Eigen::Vector3d::UnitY()) * Eigen::AngleAxisd(-0.9, Eigen::Vector3d::UnitX()))
                     .toRotationMatrix();
    T.translation() = Eigen::Vector3d(x, 0.0, 3.0);
    const cv::Mat image = source.renderer().render_camera(T, false, 1.0, 0, 0.0);
    double max_value = 0;
    cv::Point at;
    cv::minMaxLoc(image, nullptr, &max_value, nullptr, &at);
    return std::make_pair(max_value, at);
  };
  const auto a = brightest(0.0), b = brightest(0.3);
  EXPECT_GT(a.first, 200.0) << "no highlight";
  // Moving the camera by 0.3 m sideways moves floor points 1.4 m away by
  // tens of pixels; a light at infinity stays put in the image.
  EXPECT_LT(cv::norm(a.second - b.second), 3.0) << a.second << " " << b.second;
}

// The conditions of a real day, each against the same frames without it.
std::vector<StereoFrame> frames_of(const synth::SynthOptions& o, int count) {
  synth::SyntheticSource source(o);
  std::vector<StereoFrame> out;
  for (int i = 0; i < count; ++i) out.push_back(*source.next());
  return out;
}

double mean_of(const cv::Mat& image) { return cv::mean(image)[0]; }

TEST(Conditions, NoneLeavesTheRenderAsItWas) {
  // The conditions' path with nothing switched on is not taken: the frames
  // of every accuracy figure stay what they were.
  synth::SynthOptions o = test::small_options("stations", 3, {160, 128});
  synth::SynthOptions same = o;
  same.conditions.exposure_ms = 9;
  const auto a = frames_of(o, 3), b = frames_of(same, 3);
  for (int i = 0; i < 3; ++i) EXPECT_EQ(cv::norm(a[i].left, b[i].left, cv::NORM_INF), 0.0);
  EXPECT_EQ(synth::SyntheticSource(o).describe().find(";"), std::string::npos);
}

TEST(Conditions, FlickerBeatsAgainstTheFrameRateAndBandsWithARollingShutter) {
  synth::SynthOptions o = test::small_options("static", 40, {160, 128});
  synth::SynthOptions f = o;
  f.conditions.flicker_hz = 100;
  const auto clean = frames_of(o, 40), flicker = frames_of(f, 40);
  double lo = 1e9, hi = 0;
  for (int i = 0; i < 40; ++i) {
    const double ratio = mean_of(flicker[i].left) / mean_of(clean[i].left);
    lo = std::min(lo, ratio);
    hi = std::max(hi, ratio);
  }
  // 30 % deep, 0.76 of it left after 4 ms of exposure at 100 Hz: +-23 %.
  EXPECT_LT(lo, 0.85);
  EXPECT_GT(hi, 1.15);
  // The two cameras do not see the same phase.
  double worst = 0;
  for (int i = 0; i < 40; ++i) {
    const double l = mean_of(flicker[i].left) / mean_of(clean[i].left);
    const double r = mean_of(flicker[i].right) / mean_of(clean[i].right);
    worst = std::max(worst, std::abs(l - r));
  }
  EXPECT_GT(worst, 0.05);

  f.conditions.rolling_shutter = true;
  const auto bands = frames_of(f, 1);
  cv::Mat ratio_rows, clean_rows;
  cv::reduce(bands[0].left, ratio_rows, 1, cv::REDUCE_AVG, CV_64F);
  cv::reduce(clean[0].left, clean_rows, 1, cv::REDUCE_AVG, CV_64F);
  cv::Mat per_row = ratio_rows / clean_rows;
  double row_lo = 0, row_hi = 0;
  cv::minMaxLoc(per_row, &row_lo, &row_hi);
  EXPECT_GT(row_hi - row_lo, 0.3) << "no bands down the image";
}

TEST(Conditions, ExposureStepsAreWholeStopsInEachCameraByItself) {
  synth::SynthOptions o = test::small_options("static", 100, {160, 128});
  synth::SynthOptions e = o;
  e.conditions.exposure_steps = true;
  const auto clean = frames_of(o, 100), stepped = frames_of(e, 100);
  int darker = 0, brighter = 0, cameras_differ = 0;
  for (int i = 0; i < 100; ++i) {
    const double l = mean_of(stepped[i].left) / mean_of(clean[i].left);
    const double r = mean_of(stepped[i].right) / mean_of(clean[i].right);
    darker += l < 0.6;
    brighter += l > 1.4;  // (less than 2: bright parts clip)
    cameras_differ += std::abs(std::log2(l) - std::log2(r)) > 0.4;
    EXPECT_TRUE(std::abs(l - 1) < 0.02 || l < 0.6 || l > 1.4) << "frame " << i << ": " << l;
  }
  EXPECT_GT(darker, 0);
  EXPECT_GT(brighter, 0);
  EXPECT_GT(cameras_differ, 10);
}

TEST(Conditions, DimTriplesTheNoiseAtTheSameBrightness) {
  synth::SynthOptions o = test::small_options("static", 2, {160, 128});
  o.rig.noise_sigma = 1.0;
  o.noise_given = true;
  synth::SynthOptions d = o;
  d.conditions.dim = true;
  auto temporal_noise = [](const std::vector<StereoFrame>& f) {
    cv::Mat a, b, diff;
    f[0].left.convertTo(a, CV_32F);
    f[1].left.convertTo(b, CV_32F);
    cv::Scalar mean, dev;
    cv::meanStdDev(a - b, mean, dev);
    return dev[0];
  };
  const auto clean = frames_of(o, 2), dim = frames_of(d, 2);
  EXPECT_NEAR(mean_of(dim[0].left), mean_of(clean[0].left), 1.0);
  EXPECT_NEAR(temporal_noise(dim) / temporal_noise(clean), 3.0, 0.4);
}

TEST(Conditions, FastTurnsReach120DegreesASecondAndTheTruthFollows) {
  const synth::SynthOptions o = test::small_options("stations", 200, {160, 128});
  synth::SynthOptions f = o;
  f.conditions.fast = true;
  synth::SyntheticSource source(f);
  const Trajectory gt = *source.groundtruth(), walk = *synth::SyntheticSource(o).groundtruth();
  // The pan on top of the walk: the rotation from the walk's pose to the fast one.
  auto pan = [&](std::size_t i) { return Eigen::Matrix3d(walk[i].T.linear().transpose() * gt[i].T.linear()); };
  double fastest = 0, widest = 0;
  for (std::size_t i = 1; i < gt.size(); ++i) {
    const Eigen::AngleAxisd step(pan(i - 1).transpose() * pan(i));
    fastest = std::max(fastest, step.angle() * 180 / 3.14159265358979 * source.nominal_fps());
    widest = std::max(widest, Eigen::AngleAxisd(pan(i)).angle() * 180 / 3.14159265358979);
    EXPECT_EQ((gt[i].T.translation() - walk[i].T.translation()).norm(), 0.0);  // a turn on the spot
  }
  EXPECT_NEAR(fastest, 120.0, 2.0);
  EXPECT_NEAR(widest, 45.0, 1.0);
}

TEST(Conditions, VisitorsCrossTheViewAndBlurSmearsAFastTurn) {
  synth::SynthOptions o = test::small_options("static", 400, {160, 128});
  synth::SynthOptions v = o;
  v.conditions.visitors = 3;
  // Frames across the sequence: where a visitor is, the image differs from
  // the empty hall over a share of the view; the ground truth is the same.
  const auto a = frames_of(v, 400), b = frames_of(o, 400);
  int frames_with_someone = 0;
  double share_max = 0;
  for (int i = 0; i < 400; ++i) {
    cv::Mat diff;
    cv::absdiff(a[i].left, b[i].left, diff);
    const double share = cv::countNonZero(diff > 12) / static_cast<double>(diff.total());
    share_max = std::max(share_max, share);
    frames_with_someone += share > 0.02;
  }
  EXPECT_GT(frames_with_someone, 30);
  EXPECT_GT(share_max, 0.1);
  EXPECT_LT(share_max, 0.6);
  const Trajectory ta = *synth::SyntheticSource(v).groundtruth(), tb = *synth::SyntheticSource(o).groundtruth();
  for (std::size_t i = 0; i < ta.size(); ++i)
    EXPECT_EQ((ta[i].T.matrix() - tb[i].T.matrix()).cwiseAbs().maxCoeff(), 0.0);

  // Blur: a fast pan smears the image (less fine detail) at 20 ms.
  synth::SynthOptions fast = test::small_options("stations", 200, {160, 128});
  fast.conditions.fast = true;
  synth::SynthOptions blurred = fast;
  blurred.conditions.blur = true;
  blurred.conditions.exposure_ms = 20;
  auto detail = [](const cv::Mat& image) {
    cv::Mat lap;
    cv::Laplacian(image, lap, CV_32F);
    cv::Scalar mean, dev;
    cv::meanStdDev(lap, mean, dev);
    return dev[0];
  };
  const auto sharp = frames_of(fast, 30), smeared = frames_of(blurred, 30);
  EXPECT_LT(detail(smeared[29].left), 0.8 * detail(sharp[29].left));
}

// Each camera keeps the light of its last view: a view seen again, at
// another gain, is what a fresh renderer shades there, to the bit, and so
// is the other camera's and the next pose's; a scene given explicitly is
// shaded as the renderer's own.
TEST(Synthetic, AViewSeenAgainIsShadedAsAFreshRendererShadesIt) {
  synth::RigOptions rig;
  rig.size = {160, 128};
  const synth::Scene scene = synth::make_scenario("stations").scene;
  const auto fresh = [&] { return synth::Renderer(scene, rig, 3); };
  const auto same = [](const cv::Mat& a, const cv::Mat& b) {
    return a.size() == b.size() && a.type() == b.type() && std::memcmp(a.data, b.data, a.total() * a.elemSize()) == 0;
  };
  Pose here = Pose::Identity();
  here.translation() = Eigen::Vector3d(0.3, -0.1, 0.2);
  Pose there = here;
  there.translation().x() += 0.05;
  const synth::Renderer kept = fresh();
  const cv::Mat first = kept.shade_camera(here, false, 1.0);
  const cv::Mat again = kept.shade_camera(here, false, 1.3);
  EXPECT_TRUE(same(again, fresh().shade_camera(here, false, 1.3)));
  EXPECT_FALSE(same(again, first));
  EXPECT_TRUE(same(kept.shade_camera(here, true, 1.3), fresh().shade_camera(here, true, 1.3)));
  EXPECT_TRUE(same(kept.shade_camera(there, false, 1.0), fresh().shade_camera(there, false, 1.0)));
  EXPECT_TRUE(same(kept.shade_camera(here, false, 1.0, &scene), first));
}

// The laser scanner on the rig: every ray of the turn and the elevations
// hits a face of a closed room, at its true range give or take the noise.
TEST(Synthetic, ScansHitTheRoomsFacesWithTheirRangeNoise) {
  synth::Scene room = synth::make_scenario("static").scene;
  room.solids.clear();
  const synth::Renderer renderer(room, synth::RigOptions{}, 1);
  Pose T = Pose::Identity();
  T.linear() = Eigen::AngleAxisd(0.3, Eigen::Vector3d(0.1, 1.0, 0.2).normalized()).toRotationMatrix();
  T.translation() = Eigen::Vector3d(0.4, -0.2, 0.5);
  synth::ScanOptions o;
  o.step_deg = 2.0;
  for (double sigma : {0.0, 0.002}) {
    o.range_sigma_m = sigma;
    const std::vector<synth::ScanPoint> scan = renderer.scan(T, o, 5);
    // 180 azimuths, elevations -60 to +90 in steps of 2: 76 rows.
    ASSERT_EQ(scan.size(), 180u * 76u);
    double sum2 = 0, lowest = 90;
    for (const auto& p : scan) {
      const Eigen::Vector3d local = p.position.cast<double>();
      lowest = std::min(lowest, std::asin(local.z() / local.norm()) * 180 / M_PI);
      const Eigen::Vector3d w = T * local;
      double nearest = 1e9;
      for (int a = 0; a < 3; ++a)
        nearest = std::min({nearest, std::abs(w[a] - room.room.min[a]), std::abs(w[a] - room.room.max[a])});
      sum2 += nearest * nearest;
      EXPECT_GE(p.intensity, 0.0f);
      EXPECT_LE(p.intensity, 1.0f);
    }
    const double rms = std::sqrt(sum2 / static_cast<double>(scan.size()));
    EXPECT_NEAR(lowest, -60.0, 1e-3);
    // Off the faces by the range noise (along the ray, mostly across them).
    if (sigma == 0.0) {
      EXPECT_LT(rms, 1e-5);
    } else {
      EXPECT_GT(rms, 0.5 * sigma);
      EXPECT_LT(rms, 1.2 * sigma);
    }
  }
  // Nothing beyond the range (the true one: the noise comes on top).
  o.max_range_m = 2.0;
  for (const auto& p : renderer.scan(T, o, 5)) EXPECT_LE(p.position.norm(), 2.0 + 6 * o.range_sigma_m);
}

TEST(Synthetic, StationsAreWhereTheRigStandsStill) {
  EXPECT_EQ(synth::SyntheticSource(test::small_options("stations", 390)).station_frames(),
            (std::vector<int>{14, 104, 194, 284, 374}));
  EXPECT_EQ(synth::SyntheticSource(test::small_options("static", 40)).station_frames(), std::vector<int>{19});
  EXPECT_TRUE(synth::SyntheticSource(test::small_options("line", 40)).station_frames().empty());
}

}  // namespace
}  // namespace vodom
