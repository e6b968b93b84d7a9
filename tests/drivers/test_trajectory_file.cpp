// Trajectory files and exact time stamps.
#include <gtest/gtest.h>

#include <fstream>

#include "drivers/trajectory_file.h"
#include "tests/support/test_support.h"

namespace vodom {
namespace {

TEST(Seconds, FormatAndParseAreExact) {
  for (std::int64_t t : {0LL, 1LL, 999999999LL, 1000000000LL, 1403715273262142976LL, -1500000000LL}) {
    std::int64_t back = 0;
    ASSERT_TRUE(parse_seconds(format_seconds(t), back)) << t;
    EXPECT_EQ(back, t);
  }
  std::int64_t t = 0;
  EXPECT_TRUE(parse_seconds("1e-01", t));
  EXPECT_EQ(t, 100000000);
  EXPECT_TRUE(parse_seconds("12.5", t));
  EXPECT_EQ(t, 12500000000);
  EXPECT_FALSE(parse_seconds("abc", t));
  EXPECT_FALSE(parse_seconds("1.2.3", t));
  EXPECT_FALSE(parse_seconds("", t));
}

TEST(TrajectoryFile, RoundTripsInBothFormats) {
  test::TempDir dir;
  Trajectory t;
  for (int i = 0; i < 20; ++i) {
    t.push_back({1403715273262142976LL + i * 50'000'000LL,
                 test::make_pose({0.01 * i, -0.02 * i, 0.03}, {0.1 * i, -0.05 * i, 1.0 + i})});
  }
  for (TrajectoryFormat f : {TrajectoryFormat::tum, TrajectoryFormat::kitti}) {
    const std::string path = (dir.path() / "t.txt").string();
    save_trajectory(path, t, f);
    const Trajectory back = load_trajectory(path, f);
    ASSERT_EQ(back.size(), t.size());
    for (std::size_t i = 0; i < t.size(); ++i) {
      EXPECT_LT((back[i].T.matrix() - t[i].T.matrix()).cwiseAbs().maxCoeff(), 1e-8);
      EXPECT_EQ(back[i].t_ns, f == TrajectoryFormat::tum ? t[i].t_ns : static_cast<std::int64_t>(i));
    }
  }
}

TEST(TrajectoryFile, BadLinesNameFileAndLine) {
  test::TempDir dir;
  const std::string path = (dir.path() / "bad.txt").string();
  std::ofstream(path) << "# comment\n0.0 0 0 0 0 0 0 1\n0.1 0 0 zero 0 0 0 1\n";
  try {
    load_trajectory(path, TrajectoryFormat::tum);
    ADD_FAILURE() << "bad line accepted";
  } catch (const TrajectoryError& e) {
    EXPECT_NE(std::string(e.what()).find(path + ":3"), std::string::npos) << e.what();
  }
  EXPECT_THROW(load_trajectory((dir.path() / "none.txt").string(), TrajectoryFormat::tum), TrajectoryError);
  EXPECT_THROW(parse_trajectory_format("csv"), std::invalid_argument);
}

// ScannerPose.txt as vodomd writes it and vodom register reads it back.
TEST(TrajectoryFile, ScannerPosesRoundTripAndBadBlocksNameTheLine) {
  test::TempDir dir;
  const std::string path = (dir.path() / "ScannerPose.txt").string();
  const std::vector<NumberedPose> poses = {{3, test::make_pose({0.1, 0.2, -0.3}, {1.5, -0.25, 4.0})},
                                           {9, test::make_pose({-0.2, 0.05, 0.1}, {-2.0, 0.0, 12.5})}};
  for (bool mm : {true, false}) {
    std::ofstream(path) << "# the day's stations\n" << scanner_pose_text(poses, mm);
    EXPECT_TRUE(is_scanner_pose_file(path));
    const std::vector<NumberedPose> back = load_scanner_poses(path, mm);
    ASSERT_EQ(back.size(), 2u);
    for (std::size_t i = 0; i < 2; ++i) {
      EXPECT_EQ(back[i].scan, poses[i].scan);
      EXPECT_LT((back[i].T.matrix() - poses[i].T.matrix()).cwiseAbs().maxCoeff(), 1e-12);
    }
  }
  // Millimetres read as metres would be a thousand times off: the caller says which.
  EXPECT_NEAR(load_scanner_poses(path, true)[1].T.translation().z(), 0.0125, 1e-12);
  // From text (a `snapshots` reply), the same, and errors name the origin given.
  EXPECT_EQ(parse_scanner_poses(scanner_pose_text(poses, true), "vodomd", true).size(), 2u);
  EXPECT_NEAR(parse_scanner_poses(scanner_pose_text(poses, true), "vodomd", true)[1].T.translation().z(), 12.5, 1e-12);
  try {
    parse_scanner_poses("Scan: 1\n1 0 0\n", "vodomd at box:7460", true);
    ADD_FAILURE() << "a cut block accepted";
  } catch (const TrajectoryError& e) {
    EXPECT_NE(std::string(e.what()).find("vodomd at box:7460:1:"), std::string::npos) << e.what();
  }

  auto fails_at = [&](const std::string& text, const std::string& where) {
    std::ofstream(path) << text;
    try {
      load_scanner_poses(path, true);
      ADD_FAILURE() << "accepted: " << text;
    } catch (const TrajectoryError& e) {
      EXPECT_NE(std::string(e.what()).find(path + ":" + where), std::string::npos) << e.what();
    }
  };
  const std::string identity = "1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n";
  fails_at("Scan: 1\n" + identity + "Scan: 1\n" + identity, "6: scan 1 again");
  fails_at("Scan: 1\n1 0 0 0\n0 2 0 0\n0 0 1 0\n0 0 0 1\n", "1: scan 1 is not a rigid pose");
  fails_at("Scan: 1\n1 0 0 0\n0 1 0 x\n0 0 1 0\n0 0 0 1\n", "3: expected 4 numbers");
  fails_at("Scan 1\n" + identity, "1: expected 'Scan: N'");
  std::ofstream(path) << "0.0 0 0 0 0 0 0 1\n";
  EXPECT_FALSE(is_scanner_pose_file(path));
}

}  // namespace
}  // namespace vodom
