// vodomd's data path on live cameras (the fake V4L2 kernel serving rendered
// images): a camera pulled out mid-stream and plugged back in.
#include <gtest/gtest.h>
#include <linux/videodev2.h>

#include <chrono>
#include <thread>

#include "daemon/pipeline.h"
#include "drivers/stereo_cameras.h"
#include "drivers/synthetic.h"
#include "tests/support/fake_v4l2.h"
#include "tests/support/test_support.h"

namespace vodom {
namespace {

using namespace std::chrono_literals;

template <typename F>
bool wait_until(F done, std::chrono::milliseconds limit = 20s) {
  const auto end = std::chrono::steady_clock::now() + limit;
  while (std::chrono::steady_clock::now() < end) {
    if (done()) return true;
    std::this_thread::sleep_for(5ms);
  }
  return done();
}

TEST(CameraPipeline, UnplugIsNoCameraAndReplugResumesWithoutAJumpOrALeak) {
  // The rig standing in front of a textured scene; the cameras serve its images.
  synth::SyntheticSource scene(test::small_options("static", 8));
  std::vector<cv::Mat> left, right;
  while (auto f = scene.next()) {
    left.push_back(f->left);
    right.push_back(f->right);
  }
  const cv::Size size = left.front().size();
  auto spec = [&](const std::string& serial, const std::vector<cv::Mat>& images) {
    test::FakeCameraSpec s;
    s.serial = serial;
    s.formats = {{V4L2_PIX_FMT_GREY, {size}, {20.0}}};
    s.image = [&images](std::int64_t seq) { return images[static_cast<std::size_t>(seq) % images.size()]; };
    return s;
  };
  test::FakeV4l2 fake;
  fake.plug("/dev/video0", spec("L1", left));
  fake.plug("/dev/video1", spec("R1", right));

  StereoCameraOptions o;
  CameraSettings settings;
  settings.size = size;
  settings.fps = 20;
  o.left = {"left", parse_camera_selector("2bdf:0001:L1"), settings};
  o.right = {"right", parse_camera_selector("R1"), settings};
  o.calibration = scene.calibration();
  o.backoff_initial_ms = 10;
  {
    PipelineOptions options;
    options.live = true;
    Pipeline pipeline(std::make_unique<StereoCameraSource>(o, fake, fake), Params::standard(), {}, options,
                      1);
    pipeline.start();
    ASSERT_TRUE(wait_until([&] { return pipeline.latest().state == PublicState::tracking; }));
    EXPECT_EQ(public_state(pipeline.latest(), pipeline.stats(), 5.0), "tracking");

    fake.unplug("/dev/video0");
    ASSERT_TRUE(wait_until([&] { return !pipeline.stats().cameras_ok; }));
    const PipelineStats gone = pipeline.stats();
    EXPECT_EQ(public_state(pipeline.latest(), gone, 5.0), "no_camera");
    ASSERT_EQ(gone.cameras.size(), 2u);
    EXPECT_EQ(gone.cameras[0].state, CameraState::gone);
    EXPECT_EQ(gone.cameras[1].state, CameraState::streaming);
    std::this_thread::sleep_for(100ms);
    const Latest held = pipeline.latest();
    EXPECT_EQ(fake.open_descriptors(), 1);

    fake.plug("/dev/video5", spec("L1", left));
    ASSERT_TRUE(wait_until([&] {
      const Latest l = pipeline.latest();
      return pipeline.stats().cameras_ok && l.frame > held.frame + 5 && l.state == PublicState::tracking;
    }));
    const Latest back = pipeline.latest();
    EXPECT_EQ(public_state(back, pipeline.stats(), 5.0), "tracking");
    // Standing still throughout: the new segment starts where the old one ended.
    EXPECT_LT((back.T_origin_cam.translation() - held.T_origin_cam.translation()).norm(), 0.002);
    EXPECT_EQ(pipeline.stats().cameras[0].device, "/dev/video5");
    EXPECT_EQ(pipeline.stats().cameras[0].opens, 2);
    EXPECT_EQ(fake.open_descriptors(), 2);
    EXPECT_EQ(fake.mapped_buffers(), 8);
    pipeline.stop();
  }
  EXPECT_EQ(fake.open_descriptors(), 0);
  EXPECT_EQ(fake.mapped_buffers(), 0);
}

TEST(CameraPipeline, OdometerStartsANewSegmentAfterAGap) {
  synth::SyntheticSource source(test::small_options("line", 60));
  Odometer odometer(source.calibration(), Params::standard());
  Pose last = Pose::Identity();
  int index = 0;
  while (auto f = source.next()) {
    // Frames 20..29 never arrive; frame 30 is the first after the gap.
    if (index >= 20 && index < 30) {
      ++index;
      continue;
    }
    f->discontinuity = index == 30;
    const OdometryResult r = odometer.process(*f);
    if (index == 30) {
      EXPECT_TRUE(r.segment_start);
      EXPECT_EQ(r.state, TrackingState::initializing);
      EXPECT_TRUE(r.T_origin_cam.isApprox(last)) << "the pose jumped across the gap";
    } else if (index > 30) {
      EXPECT_EQ(r.state, TrackingState::tracking) << index;
      EXPECT_FALSE(r.segment_start);
    }
    last = r.T_origin_cam;
    ++index;
  }
}

}  // namespace
}  // namespace vodom
