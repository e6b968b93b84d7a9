// Replay of the vodom, KITTI and EuRoC layouts, with their failure modes.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <opencv2/imgcodecs.hpp>

#include "core/odometer.h"
#include "drivers/recorded.h"
#include "drivers/synthetic.h"
#include "tests/support/test_support.h"

namespace vodom {
namespace {
namespace fs = std::filesystem;

void write_small_sequence(const test::TempDir& dir, int frames = 5) {
  synth::SyntheticSource source(test::small_options("static", frames, {160, 128}));
  synth::write_sequence(source, dir.str());
}

std::string error_of(const std::function<void()>& f) {
  try {
    f();
  } catch (const SourceError& e) {
    return e.what();
  } catch (const CalibrationError& e) {
    return e.what();
  }
  return "";
}

TEST(VodomSequence, MissingPartnerIsSkippedWithAWarning) {
  test::TempDir dir;
  write_small_sequence(dir);
  fs::remove(dir.path() / "right" / "000002.png");
  auto seq = open_sequence(dir.str());
  EXPECT_EQ(seq->size(), 4u);
  const auto warnings = seq->take_warnings();
  ASSERT_EQ(warnings.size(), 1u);
  EXPECT_NE(warnings[0].find("left/000002"), std::string::npos) << warnings[0];
  std::vector<std::int64_t> stamps;
  while (auto f = seq->next()) stamps.push_back(f->t_ns);
  EXPECT_EQ(stamps, (std::vector<std::int64_t>{0, 50'000'000, 150'000'000, 200'000'000}));
}

TEST(VodomSequence, UnreadableImageIsSkippedWithAWarning) {
  test::TempDir dir;
  write_small_sequence(dir);
  std::ofstream(dir.path() / "left" / "000001.png") << "not a png";
  auto seq = open_sequence(dir.str());
  int frames = 0;
  while (seq->next()) ++frames;
  EXPECT_EQ(frames, 4);
  const auto warnings = seq->take_warnings();
  ASSERT_EQ(warnings.size(), 1u);
  EXPECT_NE(warnings[0].find("000001.png"), std::string::npos) << warnings[0];
}

TEST(VodomSequence, InconsistentFoldersAreClearErrors) {
  {
    test::TempDir dir;
    write_small_sequence(dir);
    std::ofstream(dir.path() / "times.txt") << "0.0\n0.05\n";
    EXPECT_NE(error_of([&] { open_sequence(dir.str()); }).find("has 2 entries, left/ has 5 images"), std::string::npos);
  }
  {
    test::TempDir dir;
    write_small_sequence(dir);
    std::ofstream(dir.path() / "times.txt") << "0.0\n0.05\nlater\n0.15\n0.2\n";
    EXPECT_NE(error_of([&] { open_sequence(dir.str()); }).find("entry 3 is not a time"), std::string::npos);
  }
  {
    test::TempDir dir;
    write_small_sequence(dir);
    fs::remove(dir.path() / "stereoCalibration.yml");
    EXPECT_NE(error_of([&] { open_sequence(dir.str()); }).find("stereoCalibration.yml: cannot open"), std::string::npos);
  }
  {
    test::TempDir dir;
    write_small_sequence(dir);
    const cv::Mat big(200, 300, CV_8U, cv::Scalar(100));
    cv::imwrite((dir.path() / "left" / "000000.png").string(), big);
    cv::imwrite((dir.path() / "right" / "000000.png").string(), big);
    auto seq = open_sequence(dir.str());
    EXPECT_NE(error_of([&] { seq->next(); }).find("image is 300x200 but the calibration is for 160x128"),
              std::string::npos);
  }
  {
    test::TempDir dir;
    EXPECT_NE(error_of([&] { open_sequence(dir.str()); }).find("not a sequence"), std::string::npos);
    EXPECT_NE(error_of([&] { open_sequence((dir.path() / "absent").string()); }).find("folder not found"),
              std::string::npos);
  }
}

TEST(KittiLayout, BrokenCalibrationIsAClearError) {
  test::TempDir dir;
  fs::create_directories(dir.path() / "image_0");
  fs::create_directories(dir.path() / "image_1");
  const cv::Mat img(40, 60, CV_8U, cv::Scalar(90));
  for (const char* cam : {"image_0", "image_1"}) cv::imwrite((dir.path() / cam / "000000.png").string(), img);
  std::ofstream(dir.path() / "times.txt") << "0.0\n";
  std::ofstream(dir.path() / "calib.txt") << "P0: 1 0 30 0 0 1 20 0 0 0 1 0\n";
  EXPECT_NE(error_of([&] { open_sequence(dir.str()); }).find("calib.txt: missing key 'P1'"), std::string::npos);
  std::ofstream(dir.path() / "calib.txt") << "P0: 1 0 30 0 0 1 20 0 0 0 1 0\nP1: 1 0 30\n";
  EXPECT_NE(error_of([&] { open_sequence(dir.str()); }).find("'P1' should have 12 numbers"), std::string::npos);
}

TEST(KittiLayout, ReadsTheSharedRecording) {
  const auto dir = test::shared_data("kitti-turn");
  if (!dir) GTEST_SKIP() << "../shared/data/kitti-turn is absent: nothing to replay";
  auto seq = open_sequence(dir->string());
  EXPECT_EQ(seq->size(), 51u);
  EXPECT_NEAR(seq->calibration().baseline_m(), 0.537, 1e-3);
  EXPECT_TRUE(seq->calibration().rectified_input);
  ASSERT_TRUE(seq->groundtruth().has_value());
  EXPECT_EQ(seq->groundtruth()->size(), 51u);
  const auto frame = seq->next();
  ASSERT_TRUE(frame.has_value());
  EXPECT_EQ(frame->left.size(), cv::Size(1241, 376));
}

TEST(EurocLayout, PairsByTimeAndSaysWhatItSkipped) {
  const auto dir = test::shared_data("euroc-static");
  if (!dir) GTEST_SKIP() << "../shared/data/euroc-static is absent: nothing to replay";
  auto seq = open_sequence(dir->string());
  EXPECT_EQ(seq->size(), 95u);
  const auto warnings = seq->take_warnings();
  bool said_missing = false;
  for (const auto& w : warnings) said_missing |= w.find("cam1/data.csv lists 4 images that are missing") != std::string::npos;
  EXPECT_TRUE(said_missing);
  EXPECT_NEAR(seq->calibration().baseline_m(), 0.110, 0.002);
  EXPECT_FALSE(seq->calibration().rectified_input);
  ASSERT_TRUE(seq->groundtruth().has_value());
  const auto frame = seq->next();
  ASSERT_TRUE(frame.has_value());
  EXPECT_EQ(frame->t_ns, 1403715273262142976LL);
  EXPECT_EQ(frame->left.size(), cv::Size(752, 480));
}

TEST(EurocLayout, BrokenSensorFileIsAClearError) {
  const auto dir = test::shared_data("euroc-static");
  if (!dir) GTEST_SKIP() << "../shared/data/euroc-static is absent: nothing to copy";
  test::TempDir tmp;
  fs::copy(*dir, tmp.path(), fs::copy_options::recursive);
  fs::permissions(tmp.path(), fs::perms::owner_all, fs::perm_options::add);
  for (const auto& e : fs::recursive_directory_iterator(tmp.path())) {
    fs::permissions(e.path(), fs::perms::owner_read | fs::perms::owner_write, fs::perm_options::add);
  }
  std::ofstream(tmp.path() / "mav0" / "cam1" / "sensor.yaml") << "%YAML:1.0\nintrinsics: [1, 2, 3]\n";
  EXPECT_NE(error_of([&] { open_sequence(tmp.str()); }).find("key 'intrinsics' should be a list of 4 numbers"),
            std::string::npos);
}

}  // namespace
}  // namespace vodom
