// `vodom calibrate` on OpenCV's real chessboard pairs: the file it writes is
// read back by the odometer and by OpenCV's own FileStorage.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "core/calibration.h"
#include "drivers/synthetic.h"
#include "tests/support/test_support.h"

namespace vodom {
namespace {
namespace fs = std::filesystem;

TEST(CalibrateCli, RealPairsGiveAFileBothReadersAccept) {
  const fs::path samples = "/usr/share/doc/opencv-doc/examples/data";
  if (!fs::exists(samples / "left01.jpg")) GTEST_SKIP() << "opencv-doc's chessboard images are not installed";
  test::TempDir dir;
  for (int i = 1; i <= 14; ++i) {
    for (const char* side : {"left", "right"}) {
      char name[32];
      std::snprintf(name, sizeof name, "%s%02d.jpg", side, i);
      if (fs::exists(samples / name)) fs::copy_file(samples / name, dir.path() / name);
    }
  }
  std::ofstream(dir.path() / "notes.txt") << "not an image";
  const std::string out = (dir.path() / "stereoCalibration.yml").string();
  std::string log;
  const std::string cmd = test::binary("vodom").string() + " calibrate --images " + dir.str() +
                          " --board 9x6 --square 25 --out " + out + " --preview " + dir.str() + "/rect.png 2>&1";
  ASSERT_EQ(test::run_command(cmd, &log), 0) << log;
  EXPECT_NE(log.find("stereo RMS"), std::string::npos) << log;
  EXPECT_NE(log.find("rectified rows"), std::string::npos) << log;
  EXPECT_GT(fs::file_size(dir.path() / "rect.png"), 10000u);

  const StereoCalibration c = load_stereo_calibration(out);
  EXPECT_EQ(c.image_size, cv::Size(640, 480));
  ASSERT_TRUE(c.rms_px.has_value());
  EXPECT_LT(*c.rms_px, 1.0);
  EXPECT_GT(c.baseline_m(), 0.0);

  cv::FileStorage fs(out, cv::FileStorage::READ);
  ASSERT_TRUE(fs.isOpened());
  for (const char* key : {"CameraMatrixL", "DistCoeffsL", "RL", "PL", "CameraMatrixR", "DistCoeffsR", "RR", "PR", "Q"}) {
    cv::Mat m;
    fs[key] >> m;
    EXPECT_FALSE(m.empty()) << key;
  }
}

TEST(CalibrateCli, ClearErrors) {
  test::TempDir dir;
  const std::string vodom = test::binary("vodom").string();
  std::string log;
  EXPECT_EQ(test::run_command(vodom + " calibrate --images " + dir.str() + " --square 25 --out x.yml 2>&1", &log), 1);
  EXPECT_NE(log.find("no image pairs"), std::string::npos) << log;
  EXPECT_EQ(test::run_command(vodom + " calibrate --images " + dir.str() + " --board 9 --square 25 --out x.yml 2>&1", &log), 2);
  EXPECT_NE(log.find("--board should be"), std::string::npos) << log;
  // A board that is never seen.
  synth::SyntheticSource source(test::small_options("static", 1, {160, 128}));
  auto f = source.next();
  cv::imwrite((dir.path() / "left01.png").string(), f->left);
  cv::imwrite((dir.path() / "right01.png").string(), f->right);
  EXPECT_EQ(test::run_command(vodom + " calibrate --images " + dir.str() + " --square 25 --out x.yml 2>&1", &log), 1);
  EXPECT_NE(log.find("was not found in any pair"), std::string::npos) << log;
  // Images of different sizes.
  cv::Mat small;
  cv::resize(f->left, small, cv::Size(80, 64));
  cv::imwrite((dir.path() / "left02.png").string(), small);
  cv::imwrite((dir.path() / "right02.png").string(), small);
  EXPECT_EQ(test::run_command(vodom + " calibrate --images " + dir.str() + " --square 25 --out x.yml 2>&1", &log), 1);
  EXPECT_NE(log.find("differs from the first image's 160x128"), std::string::npos) << log;
}

}  // namespace
}  // namespace vodom

namespace vodom {
namespace {

TEST(CalibrateCli, LiveCaptureFromASource) {
  test::TempDir dir;
  const std::string out = (dir.path() / "live.yml").string();
  std::string log;
  const std::string cmd = test::binary("vodom").string() +
                          " calibrate --source synthetic:chessboard --size 480x384 --square 40 --views 10 --save " +
                          dir.str() + "/taken --out " + out + " 2>&1";
  ASSERT_EQ(test::run_command(cmd, &log), 0) << log;
  EXPECT_NE(log.find("view  1 taken"), std::string::npos) << log;
  EXPECT_NE(log.find("image cells"), std::string::npos) << log;
  EXPECT_TRUE(std::filesystem::exists(dir.path() / "taken" / "left01.png"));
  const StereoCalibration c = load_stereo_calibration(out);
  synth::SynthOptions o;
  o.scenario = "chessboard";
  o.rig.size = {480, 384};
  const synth::SyntheticSource truth(o);
  EXPECT_NEAR(c.K_left(0, 0), truth.calibration().K_left(0, 0), 0.005 * truth.calibration().K_left(0, 0)) << log;
  EXPECT_NEAR(cv::norm(*c.T), 0.12, 0.005 * 0.12) << log;
  EXPECT_LT(*c.rms_px, 0.3) << log;
}

}  // namespace
}  // namespace vodom
