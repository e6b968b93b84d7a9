// vodomd's data path on live cameras (the fake V4L2 kernel serving rendered
// images): a camera pulled out mid-stream and plugged back in, and what the
// server answers meanwhile.
#include <gtest/gtest.h>
#include <linux/videodev2.h>

#include <chrono>
#include <thread>

#include "daemon/journal.h"
#include "daemon/pipeline.h"
#include "daemon/server.h"
#include "drivers/stereo_cameras.h"
#include "drivers/synthetic.h"
#include "tests/daemon/daemon_harness.h"
#include "tests/support/fake_v4l2.h"
#include "tests/support/test_support.h"

namespace vodom {
namespace {

using namespace std::chrono_literals;

// The rig standing in front of a textured scene; two fake cameras serve its images.
struct FakeRig {
  FakeRig() {
    synth::SyntheticSource scene(test::small_options("static", 8));
    while (auto f = scene.next()) {
      left.push_back(f->left);
      right.push_back(f->right);
    }
    calibration = scene.calibration();
    fake.plug("/dev/video0", spec("L1", left));
    fake.plug("/dev/video1", spec("R1", right));
  }
  test::FakeCameraSpec spec(const std::string& serial, const std::vector<cv::Mat>& images) const {
    test::FakeCameraSpec s;
    s.serial = serial;
    s.formats = {{V4L2_PIX_FMT_GREY, {images.front().size()}, {20.0}}};
    s.image = [&images](std::int64_t seq) { return images[static_cast<std::size_t>(seq) % images.size()]; };
    return s;
  }
  std::unique_ptr<FrameSource> source() {
    StereoCameraOptions o;
    CameraSettings settings;
    settings.size = left.front().size();
    settings.fps = 20;
    o.left = {"left", parse_camera_selector("2bdf:0001:L1"), settings};
    o.right = {"right", parse_camera_selector("R1"), settings};
    o.calibration = calibration;
    o.backoff_initial_ms = 10;
    return std::make_unique<StereoCameraSource>(o, fake, fake);
  }
  std::vector<cv::Mat> left, right;
  StereoCalibration calibration;
  test::FakeV4l2 fake;
};

TEST(CameraPipeline, UnplugIsNoCameraAndReplugResumesWithoutAJumpOrALeak) {
  FakeRig rig;
  test::FakeV4l2& fake = rig.fake;
  // Paced on the monotonic clock, as real cameras are: the camera plugged back
  // in stamps its frames on the same time line as the one that kept
  // streaming, however long the capture thread took to open it. (Unpaced, the
  // other camera runs ahead by as many frames as it delivered meanwhile, and
  // the two would never pair again.)
  fake.set_paced(true);
  {
    PipelineOptions options;
    options.live = true;
    Pipeline pipeline(rig.source(), profile_named("default"), {}, options, 1);
    pipeline.start();
    ASSERT_TRUE(test::wait_until([&] { return pipeline.report().state == PublicState::tracking; }, 20));

    fake.unplug("/dev/video0");
    ASSERT_TRUE(test::wait_until([&] { return !pipeline.stats().cameras_ok; }, 20));
    const PoseReport unplugged = pipeline.report();
    const PipelineStats& gone = unplugged.stats;
    EXPECT_EQ(unplugged.state, PublicState::no_camera);
    EXPECT_NE(unplugged.reason.find("left camera is gone"), std::string::npos) << unplugged.reason;
    ASSERT_EQ(gone.cameras.size(), 2u);
    EXPECT_EQ(gone.cameras[0].state, CameraState::gone);
    EXPECT_EQ(gone.cameras[1].state, CameraState::streaming);
    // With one camera gone no pair is formed: once the worker has processed
    // every captured frame, the pose is held.
    ASSERT_TRUE(test::wait_until([&] {
      const PipelineStats st = pipeline.stats();
      return st.frames_processed + st.frames_dropped == st.frames_captured;
    }, 20));
    const Latest held = pipeline.latest();
    EXPECT_EQ(fake.open_descriptors(), 1);

    fake.plug("/dev/video5", rig.spec("L1", rig.left));
    ASSERT_TRUE(test::wait_until([&] {
      const Latest l = pipeline.latest();
      return pipeline.stats().cameras_ok && l.frame > held.frame + 5 && l.tracking == TrackingState::tracking;
    }, 20));
    const PoseReport resumed = pipeline.report();
    const Latest& back = resumed.latest;
    EXPECT_EQ(resumed.state, PublicState::tracking);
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

TEST(CameraPipeline, SnapshotAfterUnplugIsRefusedAndNothingIsStored) {
  // vodomd's parts in this process, on a real socket: the pipeline on the
  // fake cameras, the journal in a real folder, the server on loopback.
  FakeRig rig;
  test::TempDir dir;
  Journal journal(dir.str());
  Config config;
  config.listen = {"127.0.0.1:" + std::to_string(test::free_port())};
  config.unix_socket.clear();
  config.state_dir = dir.str();  // the held pose goes beside the journal, not to the system's folder
  PipelineOptions options;
  options.live = true;
  Pipeline pipeline(rig.source(), profile_named("default"), {}, options, journal.last_epoch() + 1);
  boost::asio::io_context io;
  Server server(io, config, pipeline, journal, "test");
  server.listen();
  pipeline.start();
  std::thread network([&io] { io.run(); });
  const int port = std::stoi(config.listen.front().substr(config.listen.front().rfind(':') + 1));
  {
    test::LineClient client(port);
    ASSERT_EQ(client.read_json()["class"], "version");
    test::wait_for_pose(client, [](const nlohmann::json& p) { return p["state"] == "tracking"; }, 20);
    const nlohmann::json stored = client.request("snapshot before");
    ASSERT_TRUE(stored["ok"].get<bool>()) << stored.dump();

    rig.fake.unplug("/dev/video1");
    const nlohmann::json pose =
        test::wait_for_pose(client, [](const nlohmann::json& p) { return p["state"] == "no_camera"; }, 20);
    EXPECT_NE(pose["reason"].get<std::string>().find("right camera is gone"), std::string::npos) << pose.dump();
    // The last pose is still there, but it is no longer where the rig is.
    const nlohmann::json refused = client.request("snapshot after");
    EXPECT_FALSE(refused["ok"].get<bool>()) << refused.dump();
    EXPECT_EQ(refused["error"]["code"], "not_tracking") << refused.dump();
    EXPECT_EQ(refused["error"]["state"], "no_camera") << refused.dump();
    EXPECT_NE(refused["error"]["message"].get<std::string>().find("right camera is gone"), std::string::npos)
        << refused.dump();
    const nlohmann::json health = client.request("health");
    EXPECT_EQ(health["state"], "no_camera") << health.dump();
    const nlohmann::json list = client.request("snapshots");
    ASSERT_EQ(list["snapshots"].size(), 1u) << list.dump();
    EXPECT_EQ(list["snapshots"][0]["scan"], "before");
  }
  EXPECT_EQ(journal.last_seq(), 1);
  boost::asio::post(io, [&] { server.stop(); });
  network.join();
  pipeline.stop();
}

}  // namespace
}  // namespace vodom
