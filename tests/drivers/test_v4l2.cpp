// V4L2 capture, camera identity and the live stereo source, against the fake
// V4L2 kernel: the real capture code runs unchanged on top of it.
#include <gtest/gtest.h>
#include <linux/videodev2.h>

#include <cmath>

#include "core/odometer.h"
#include "drivers/stereo_cameras.h"
#include "drivers/synthetic.h"
#include "drivers/v4l2_camera.h"
#include "tests/support/fake_v4l2.h"
#include "tests/support/test_support.h"

namespace vodom {
namespace {

using test::FakeCameraSpec;
using test::FakeFormat;
using test::FakeV4l2;

const cv::Size kSize{64, 48};

FakeCameraSpec camera(const std::string& serial, std::vector<FakeFormat> formats = {}) {
  FakeCameraSpec s;
  s.serial = serial;
  s.formats = formats.empty() ? std::vector<FakeFormat>{{V4L2_PIX_FMT_GREY, {kSize, {128, 96}}, {60.0, 30.0}}}
                              : std::move(formats);
  return s;
}

CameraSettings settings(cv::Size size = kSize, double fps = 60) {
  CameraSettings s;
  s.size = size;
  s.fps = fps;
  return s;
}

TimedImage grab_one(V4l2Camera& cam) {
  for (int i = 0; i < 10; ++i) {
    GrabResult g = cam.grab(100);
    if (g.status == GrabResult::Status::frame) return g.image;
  }
  ADD_FAILURE() << "no frame";
  return {};
}

TEST(V4l2Capture, DeliversGreyFramesWithStampsAndCountsSequenceGaps) {
  FakeV4l2 fake;
  FakeCameraSpec spec = camera("L1");
  spec.drop_after = {2};  // the driver loses frame 3
  fake.plug("/dev/video0", spec);
  {
    V4l2Camera cam(fake, "/dev/video0", settings());
    EXPECT_EQ(cam.fourcc(), "GREY");
    EXPECT_EQ(cam.size(), kSize);
    EXPECT_DOUBLE_EQ(cam.fps(), 60.0);
    std::vector<TimedImage> frames;
    for (int i = 0; i < 5; ++i) frames.push_back(grab_one(cam));
    const std::int64_t expected_seq[] = {0, 1, 2, 4, 5};
    for (int i = 0; i < 5; ++i) {
      EXPECT_EQ(frames[i].sequence, expected_seq[i]);
      EXPECT_EQ(frames[i].image.size(), kSize);
      EXPECT_EQ(cv::norm(frames[i].image, FakeV4l2::pattern(kSize, expected_seq[i]), cv::NORM_INF), 0.0) << i;
      // The driver's monotonic stamp: 1 s + sequence / 60 Hz.
      EXPECT_NEAR(static_cast<double>(frames[i].t_ns), 1e9 + expected_seq[i] * 1e9 / 60.0, 1000.0) << i;
    }
    EXPECT_EQ(cam.stats().frames, 5);
    EXPECT_EQ(cam.stats().dropped, 1);
    EXPECT_EQ(fake.open_descriptors(), 1);
    EXPECT_EQ(fake.mapped_buffers(), 4);
  }
  EXPECT_EQ(fake.open_descriptors(), 0);
  EXPECT_EQ(fake.mapped_buffers(), 0);
}

TEST(V4l2Capture, ConvertsY16YuyvAndMjpegAndFlips) {
  struct Case {
    std::uint32_t fourcc;
    double tolerance;
  };
  for (const Case c :
       {Case{V4L2_PIX_FMT_Y16, 0.0}, Case{V4L2_PIX_FMT_YUYV, 0.0}, Case{V4L2_PIX_FMT_MJPEG, 12.0}}) {
    FakeV4l2 fake;
    fake.plug("/dev/video0", camera("L1", {{c.fourcc, {kSize}, {60.0}}}));
    CameraSettings s = settings();
    s.flip = true;
    V4l2Camera cam(fake, "/dev/video0", s);
    EXPECT_EQ(cam.fourcc(), fourcc_text(c.fourcc));
    const TimedImage f = grab_one(cam);
    ASSERT_EQ(f.image.type(), CV_8U);
    cv::Mat expected;
    cv::flip(FakeV4l2::pattern(kSize, 0), expected, -1);
    EXPECT_LE(cv::norm(f.image, expected, cv::NORM_L1) / kSize.area(), c.tolerance + 1e-9)
        << fourcc_text(c.fourcc);
  }
}

TEST(V4l2Capture, PrefersGreyAndSetsManualExposureAndGain) {
  FakeV4l2 fake;
  fake.plug("/dev/video0", camera("L1", {{V4L2_PIX_FMT_MJPEG, {kSize}, {60.0}},
                                         {V4L2_PIX_FMT_YUYV, {kSize}, {60.0}},
                                         {V4L2_PIX_FMT_GREY, {kSize}, {60.0}}}));
  CameraSettings s = settings();
  s.exposure_us = 5000;
  s.gain = 12;
  V4l2Camera cam(fake, "/dev/video0", s);
  EXPECT_EQ(cam.fourcc(), "GREY");
  EXPECT_EQ(fake.control("/dev/video0", V4L2_CID_EXPOSURE_AUTO), V4L2_EXPOSURE_MANUAL);
  EXPECT_EQ(fake.control("/dev/video0", V4L2_CID_EXPOSURE_ABSOLUTE), 50);  // 100 us units
  EXPECT_EQ(fake.control("/dev/video0", V4L2_CID_GAIN), 12);
}

TEST(V4l2Capture, ConfigurationErrorsSayWhatTheCameraOffers) {
  FakeV4l2 fake;
  fake.plug("/dev/video0", camera("L1"));
  try {
    V4l2Camera cam(fake, "/dev/video0", settings({1280, 1024}));
    FAIL() << "a size the camera does not have was accepted";
  } catch (const CameraConfigError& e) {
    const std::string m = e.what();
    EXPECT_NE(m.find("/dev/video0"), std::string::npos) << m;
    EXPECT_NE(m.find("1280x1024"), std::string::npos) << m;
    EXPECT_NE(m.find("GREY 64x48 @ 60/30 fps"), std::string::npos) << m;
    EXPECT_NE(m.find("GREY 128x96"), std::string::npos) << m;
  }
  try {
    V4l2Camera cam(fake, "/dev/video0", settings(kSize, 90));
    FAIL() << "a rate the camera does not have was accepted";
  } catch (const CameraConfigError& e) {
    EXPECT_NE(std::string(e.what()).find("does not run at 90"), std::string::npos) << e.what();
  }
  CameraSettings s = settings();
  s.gain = 100;
  EXPECT_THROW(V4l2Camera(fake, "/dev/video0", s), CameraConfigError);
  FakeV4l2 rgb;
  rgb.plug("/dev/video0", camera("L1", {{V4L2_PIX_FMT_RGB24, {kSize}, {60.0}}}));
  try {
    V4l2Camera cam(rgb, "/dev/video0", settings());
    FAIL();
  } catch (const CameraConfigError& e) {
    EXPECT_NE(std::string(e.what()).find("no readable format"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("RGB3 64x48"), std::string::npos) << e.what();
  }
  // Nothing stays open after a refused configuration.
  EXPECT_EQ(fake.open_descriptors(), 0);
  EXPECT_EQ(fake.mapped_buffers(), 0);
}

TEST(V4l2Capture, UnplugMidStreamIsCameraGoneAndReleasesEverything) {
  FakeV4l2 fake;
  fake.plug("/dev/video0", camera("L1"));
  {
    V4l2Camera cam(fake, "/dev/video0", settings());
    grab_one(cam);
    fake.unplug("/dev/video0");
    EXPECT_THROW(cam.grab(100), CameraGone);
  }
  EXPECT_EQ(fake.open_descriptors(), 0);
  EXPECT_EQ(fake.mapped_buffers(), 0);
  EXPECT_THROW(V4l2Camera(fake, "/dev/video0", settings()), CameraGone);
}

TEST(V4l2Capture, QueryListsFormatsSizesRatesAndControls) {
  FakeV4l2 fake;
  fake.plug("/dev/video3", camera("L1"));
  const CameraInfo info = query_camera(fake, "/dev/video3");
  EXPECT_EQ(info.driver, "fake");
  ASSERT_EQ(info.formats.size(), 1u);
  EXPECT_EQ(info.formats[0].fourcc, "GREY");
  ASSERT_EQ(info.formats[0].sizes.size(), 2u);
  EXPECT_EQ(info.formats[0].sizes[1].size, cv::Size(128, 96));
  EXPECT_EQ(info.formats[0].sizes[0].fps, (std::vector<double>{60.0, 30.0}));
  EXPECT_EQ(info.controls.size(), 3u);
  EXPECT_EQ(fake.open_descriptors(), 0);
}

StereoCameraOptions rig_options() {
  StereoCameraOptions o;
  o.left = {"left", {"L1", {}, {}, {}}, settings()};
  o.right = {"right", {"R1", {}, {}, {}}, settings()};
  o.backoff_initial_ms = 10;
  o.backoff_max_ms = 40;
  return o;
}

std::optional<StereoFrame> next_frame(StereoCameraSource& source, int attempts = 50) {
  for (int i = 0; i < attempts; ++i) {
    if (auto f = source.next()) return f;
  }
  return std::nullopt;
}

TEST(StereoCameras, PairsFramesOfTheTwoSerialsWhateverTheirNodes) {
  FakeV4l2 fake;
  // Boot order put the right camera first, and a third camera is present.
  fake.plug("/dev/video0", camera("R1"));
  fake.plug("/dev/video2", camera("OTHER"));
  FakeCameraSpec left = camera("L1");
  left.phase_ns = 3'000'000;  // free-running: 3 ms behind
  fake.plug("/dev/video4", left);
  StereoCameraSource source(rig_options(), fake, fake);
  const auto status = source.status();
  EXPECT_EQ(status[0].device, "/dev/video4");
  EXPECT_EQ(status[1].device, "/dev/video0");
  for (int i = 0; i < 10; ++i) {
    const auto f = next_frame(source);
    ASSERT_TRUE(f);
    EXPECT_EQ(f->discontinuity, i == 0);
    EXPECT_EQ(f->t_ns_right - f->t_ns, -3'000'000);
    EXPECT_EQ(f->left.size(), kSize);
  }
  EXPECT_NEAR(1e-6 * source.pairing().mean_abs_skew_ns, 3.0, 1e-6);
  EXPECT_EQ(fake.open_descriptors(), 2);  // the third camera was never opened
}

TEST(StereoCameras, UnplugAndReplugResumeWithoutLeaksAndIgnoreOtherSerials) {
  FakeV4l2 fake;
  fake.plug("/dev/video0", camera("L1"));
  fake.plug("/dev/video1", camera("R1"));
  StereoCameraSource source(rig_options(), fake, fake);
  for (int i = 0; i < 5; ++i) ASSERT_TRUE(next_frame(source));
  const int fds = fake.open_descriptors(), maps = fake.mapped_buffers();
  EXPECT_EQ(fds, 2);
  EXPECT_EQ(maps, 8);

  fake.unplug_after("/dev/video0", 2);
  int before_gap = 0;
  while (auto f = source.next()) {
    ++before_gap;
    ASSERT_LT(before_gap, 10);
  }
  EXPECT_FALSE(source.cameras_ok());
  EXPECT_EQ(source.status()[0].state, CameraState::gone);
  EXPECT_EQ(fake.open_descriptors(), 1);  // the left one closed
  EXPECT_EQ(fake.mapped_buffers(), 4);

  // Another camera in the left's port is not the left camera.
  fake.plug("/dev/video0", camera("STRANGER"));
  for (int i = 0; i < 3; ++i) EXPECT_FALSE(source.next());
  EXPECT_EQ(source.status()[0].state, CameraState::gone);
  fake.unplug("/dev/video0");

  // The left camera comes back elsewhere: capture resumes, flagged.
  fake.plug("/dev/video7", camera("L1"));
  const auto f = next_frame(source);
  ASSERT_TRUE(f);
  EXPECT_TRUE(f->discontinuity);
  EXPECT_TRUE(source.cameras_ok());
  EXPECT_EQ(source.status()[0].device, "/dev/video7");
  EXPECT_EQ(source.status()[0].opens, 2);
  const auto g = next_frame(source);
  ASSERT_TRUE(g);
  EXPECT_FALSE(g->discontinuity);
  EXPECT_EQ(fake.open_descriptors(), fds);
  EXPECT_EQ(fake.mapped_buffers(), maps);
  const auto warnings = source.take_warnings();
  ASSERT_FALSE(warnings.empty());
  EXPECT_NE(warnings.front().find("left camera lost"), std::string::npos) << warnings.front();
}

TEST(StereoCameras, AMissingCameraIsNamedWithWhatIsConnected) {
  FakeV4l2 fake;
  fake.plug("/dev/video0", camera("L1"));
  fake.plug("/dev/video1", camera("X9"));
  StereoCameraSource source(rig_options(), fake, fake);
  EXPECT_FALSE(source.cameras_ok());
  const auto warnings = source.take_warnings();
  ASSERT_EQ(warnings.size(), 1u);
  EXPECT_NE(warnings[0].find("right camera (serial R1) is not connected"), std::string::npos) << warnings[0];
  EXPECT_NE(warnings[0].find("serial X9 (2bdf:0001) at /dev/video1"), std::string::npos) << warnings[0];
  EXPECT_FALSE(source.next());
  // A camera that cannot do its settings stops the start with its offer.
  FakeV4l2 small;
  small.plug("/dev/video0", camera("L1"));
  small.plug("/dev/video1", camera("R1"));
  StereoCameraOptions o = rig_options();
  o.right.settings.size = {1280, 1024};
  try {
    StereoCameraSource bad(o, small, small);
    FAIL();
  } catch (const CameraConfigError& e) {
    EXPECT_NE(std::string(e.what()).find("right camera (serial R1)"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("GREY 64x48"), std::string::npos) << e.what();
  }
  EXPECT_EQ(small.open_descriptors(), 0);  // the left camera, opened first, is closed again
  EXPECT_EQ(small.mapped_buffers(), 0);
}

TEST(StereoCameras, ReportListsIdentityNodeFormatsAndControls) {
  FakeV4l2 fake;
  fake.plug("/dev/video2", camera("A7"));
  const std::string r = camera_report(fake, fake);
  EXPECT_NE(r.find("camera serial A7  id 2bdf:0001"), std::string::npos) << r;
  EXPECT_NE(r.find("/dev/video2"), std::string::npos) << r;
  EXPECT_NE(r.find("config: 2bdf:0001:A7"), std::string::npos) << r;
  EXPECT_NE(r.find("GREY (fake format): 64x48@60/30 128x96"), std::string::npos) << r;
  EXPECT_NE(r.find("control Gain = 0 (0..48"), std::string::npos) << r;
  EXPECT_EQ(fake.open_descriptors(), 0);
  FakeV4l2 none;
  EXPECT_NE(camera_report(none, none).find("no USB camera"), std::string::npos);
}

TEST(CameraSelector, SerialIdsAndPaths) {
  const CameraSelector a = parse_camera_selector("SN123");
  EXPECT_EQ(a.serial, "SN123");
  EXPECT_FALSE(a.vendor);
  const CameraSelector b = parse_camera_selector("2bdf:0001:SN9");
  EXPECT_EQ(*b.vendor, 0x2bdf);
  EXPECT_EQ(*b.product, 0x0001);
  EXPECT_EQ(b.serial, "SN9");
  EXPECT_TRUE(b.matches({0x2bdf, 0x0001, "SN9", "1-2", "/dev/video0"}));
  EXPECT_FALSE(b.matches({0x2bdf, 0x0002, "SN9", "1-2", "/dev/video0"}));
  EXPECT_FALSE(b.matches({0x2bdf, 0x0001, "SN90", "1-2", "/dev/video0"}));
  EXPECT_EQ(parse_camera_selector("/dev/v4l/by-id/usb-x-video-index0").by_id,
            "/dev/v4l/by-id/usb-x-video-index0");
  EXPECT_THROW(parse_camera_selector(""), std::invalid_argument);
  EXPECT_THROW(parse_camera_selector("zz:01:S"), std::invalid_argument);
  EXPECT_THROW(parse_camera_selector("2bdf:0001:"), std::invalid_argument);
}

}  // namespace
}  // namespace vodom
