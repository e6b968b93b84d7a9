// The Odometer on degenerate input: black frames, mismatched images, a flat
// wall; the pose stays finite and the state says what happened.
#include <gtest/gtest.h>

#include <opencv2/imgproc.hpp>

#include "core/odometer.h"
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

TEST(Odometer, BlackFramesAreReportedAndThePoseHeld) {
  synth::SyntheticSource source(test::small_options("static", 4));
  Odometer odometer(source.calibration(), Params::seed());
  const cv::Mat black = cv::Mat::zeros(256, 320, CV_8U);
  OdometryResult r = odometer.process(frame_of(0, black, black));
  EXPECT_EQ(r.state, TrackingState::initializing);
  EXPECT_EQ(r.features, 0);
  for (int i = 1; i < 4; ++i) {
    r = odometer.process(frame_of(i, black, black));
    EXPECT_EQ(r.state, TrackingState::lost);
    EXPECT_NE(r.motion, MotionStatus::ok);
    EXPECT_TRUE(r.T_origin_cam.isApprox(Pose::Identity()));
    EXPECT_EQ(r.quality, 0.0);
  }
  // Texture returns: tracking resumes from the held pose.
  source.next();
  auto a = source.next(), b = source.next();
  odometer.process(*a);
  r = odometer.process(*b);
  EXPECT_EQ(r.state, TrackingState::tracking);
  EXPECT_TRUE(r.T_origin_cam.matrix().allFinite());
  EXPECT_LT(r.T_origin_cam.translation().norm(), 0.05);
}

TEST(Odometer, EmptyOrMismatchedImagesDoNotThrow) {
  synth::SyntheticSource source(test::small_options("static", 2));
  Odometer odometer(source.calibration(), Params::seed());
  auto good = source.next();
  EXPECT_NO_THROW(odometer.process(frame_of(0, cv::Mat(), cv::Mat())));
  EXPECT_NO_THROW(odometer.process(frame_of(1, good->left, cv::Mat::zeros(10, 10, CV_8U))));
  const OdometryResult r = odometer.process(*good);
  EXPECT_TRUE(r.T_origin_cam.matrix().allFinite());
  // 16-bit and colour images are accepted.
  cv::Mat wide, colour;
  good->left.convertTo(wide, CV_16U, 257.0);
  cv::cvtColor(good->right, colour, cv::COLOR_GRAY2BGR);
  EXPECT_NO_THROW(odometer.process(frame_of(2, wide, colour)));
}

TEST(Odometer, ResetOriginMakesTheCurrentPoseTheOrigin) {
  synth::SyntheticSource source(test::small_options("line", 50));
  Odometer odometer(source.calibration(), Params::seed());
  for (int i = 0; i < 5; ++i) odometer.process(*source.next());
  EXPECT_GT(odometer.pose().translation().norm(), 1.2);  // four steps of ~0.4 m
  odometer.reset_origin();
  EXPECT_TRUE(odometer.pose().isApprox(Pose::Identity()));
  const OdometryResult r = odometer.process(*source.next());
  EXPECT_EQ(r.state, TrackingState::tracking);
  EXPECT_LT(r.T_origin_cam.translation().norm(), 0.6);  // one step of ~0.4 m
}

TEST(Odometer, AStereoWindowWiderThanTheTemporalOneTracks) {
  // The keyframe method's pyramids serve both steps: their border must fit
  // the wider window, whichever step it belongs to.
  synth::SyntheticSource source(test::small_options("line", 200));
  for (const bool stereo_wider : {true, false}) {
    Params params = Params::standard();
    (stereo_wider ? params.stereo : params.temporal).window_px = 17;
    Odometer odometer(source.calibration(), params);
    source.rewind();
    OdometryResult r;
    for (int i = 0; i < 6; ++i) ASSERT_NO_THROW(r = odometer.process(*source.next())) << "frame " << i;
    EXPECT_EQ(r.state, TrackingState::tracking) << (stereo_wider ? "stereo" : "temporal") << " window wider";
  }
}

}  // namespace
}  // namespace vodom
