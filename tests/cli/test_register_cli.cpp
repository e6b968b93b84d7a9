// `vodom synth --scans` and `vodom register` as a user runs them: scans of
// the stations written, registered from drifted poses with a bad scan, a
// scan without overlap and a missing pose among them.
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>

#include "core/metrics.h"
#include "drivers/point_files.h"
#include "drivers/trajectory_file.h"
#include "tests/support/test_support.h"

namespace vodom {
namespace {

using nlohmann::json;

TEST(RegisterCli, ScansOfTheStationsRegisteredAroundBadInput) {
  test::TempDir dir;
  const std::string seq = (dir.path() / "seq").string();
  std::string log;
  ASSERT_EQ(test::run_command(test::binary("vodom").string() + " synth --scenario stations --out " + seq +
                                  " --size 160x128 --frames 200 --scans --scan-step 1 2>&1",
                              &log),
            0)
      << log;
  EXPECT_NE(log.find("wrote 5 scans"), std::string::npos) << log;
  const std::filesystem::path scans = std::filesystem::path(seq) / "scans";
  for (const char* f : {"001.ply", "005.ply", "truth.txt", "frames.txt"}) EXPECT_TRUE(std::filesystem::exists(scans / f)) << f;
  EXPECT_TRUE(std::filesystem::exists(std::filesystem::path(seq) / "stereoAlign.yml"));
  const Trajectory truth = load_trajectory((scans / "truth.txt").string(), TrajectoryFormat::tum);
  ASSERT_EQ(truth.size(), 5u);

  // A file that is no PLY, and a scan 100 m away from everything.
  std::ofstream((scans / "006.ply").string()) << "not a cloud\n";
  std::vector<Eigen::Vector3f> far;
  for (const Eigen::Vector3d& p : load_ply_points((scans / "004.ply").string()))
    far.push_back((p + Eigen::Vector3d(100, 0, 0)).cast<float>());
  save_ply_cloud((scans / "007.ply").string(), far);

  // The poses, relative to the first scan, drifting 2 cm and 0.3 deg a
  // scan; scan 5's is missing, 6 and 7 have scan 4's.
  std::vector<NumberedPose> poses;
  for (int k : {1, 2, 3, 4, 6, 7}) {
    const int i = std::min(k, 4) - 1;
    Pose drift = Pose::Identity();
    drift.linear() = Eigen::AngleAxisd(0.3 * i * M_PI / 180, Eigen::Vector3d::UnitZ()).toRotationMatrix();
    drift.translation() = Eigen::Vector3d(0.02 * i, 0, 0);
    poses.push_back({k, truth[0].T.inverse() * truth[static_cast<std::size_t>(i)].T * drift});
  }
  const std::string pose_file = (dir.path() / "ScannerPose.txt").string();
  std::ofstream(pose_file) << scanner_pose_text(poses, true);

  const std::string out = (dir.path() / "refined.txt").string(), merged = (dir.path() / "merged.ply").string();
  std::string report;
  ASSERT_EQ(test::run_command(test::binary("vodom").string() + " register --scans " + scans.string() + " --poses " +
                                  pose_file + " --out " + out + " --merged " + merged + " --json",
                              &report),
            0)
      << report;
  const json r = json::parse(report);
  std::map<std::string, json> by_name;
  for (const json& s : r["scans"]) by_name[s["scan"]] = s;
  for (const char* name : {"001.ply", "002.ply", "003.ply", "004.ply"}) EXPECT_TRUE(by_name[name]["registered"]) << name;
  EXPECT_EQ(by_name["005.ply"]["problem"], "no pose for it");
  EXPECT_NE(by_name["006.ply"]["problem"].get<std::string>().find("not a PLY file"), std::string::npos);
  EXPECT_NE(by_name["007.ply"]["problem"].get<std::string>().find("no registered pair"), std::string::npos);
  EXPECT_TRUE(by_name["001.ply"]["fixed"]);

  // The refined poses, in the format and units read, every pose given.
  const std::vector<NumberedPose> refined = load_scanner_poses(out, true);
  ASSERT_EQ(refined.size(), poses.size());
  double largest_mm = 0, largest_deg = 0;
  for (const NumberedPose& p : refined) {
    if (p.scan > 4) continue;
    const Pose t = truth[0].T.inverse() * truth[static_cast<std::size_t>(p.scan - 1)].T;
    largest_mm = std::max(largest_mm, 1e3 * (p.T.translation() - t.translation()).norm());
    largest_deg = std::max(largest_deg, rotation_angle_deg(p.T.linear().transpose() * t.linear()));
  }
  std::printf("[ figures  ] register, stations at 1 deg: largest error %.2f mm, %.4f deg (the poses given: up to "
              "60 mm, 0.9 deg)\n",
              largest_mm, largest_deg);
  // The plumbing, on scans at a coarse 1 deg (rings 17 cm apart at 10 m):
  // measured 10.6 mm, 0.042 deg, against up to 60 mm and 0.9 deg given
  // (the accuracy at a finer step: test_registration.cpp); bounds measured
  // + half.
  EXPECT_LT(largest_mm, 16.0);
  EXPECT_LT(largest_deg, 0.065);
  // Scan 7 has no partner: the odometer's step from scan 4 (through 6)
  // places it.
  const Pose step = poses[3].T.inverse() * poses.back().T, now = refined[3].T.inverse() * refined.back().T;
  EXPECT_LT((step.translation() - now.translation()).norm(), 1e-4);
  // The merged cloud holds every readable scan with a pose.
  std::size_t points = 0;
  for (const char* f : {"001.ply", "002.ply", "003.ply", "004.ply", "007.ply"})
    points += load_ply_points((scans / f).string()).size();
  EXPECT_EQ(load_ply_points(merged).size(), points);

  // Feedback only where each scan names its snapshot: a scan called
  // otherwise would send a correction to the wrong one.
  std::filesystem::copy_file(scans / "002.ply", dir.path() / "hall.ply");
  ASSERT_EQ(test::run_command(test::binary("vodom").string() + " register --poses " + pose_file + " --feedback 127.0.0.1:1 " +
                                  (scans / "001.ply").string() + " " + (dir.path() / "hall.ply").string() + " 2>&1",
                              &log),
            2)
      << log;
  EXPECT_NE(log.find("--feedback needs every scan's file name to end in its snapshot's number"), std::string::npos) << log;

  // A broken pose file is named with its line, and nothing is written.
  std::ofstream(pose_file) << "Scan: 1\n1 0 0 0\n0 1 0 0\n0 0 1\n";
  std::filesystem::remove(out);
  ASSERT_EQ(test::run_command(test::binary("vodom").string() + " register --scans " + scans.string() + " --poses " +
                                  pose_file + " --out " + out + " 2>&1",
                              &log),
            1)
      << log;
  EXPECT_NE(log.find("ScannerPose.txt:1: the file ends before the 4 rows of scan 1"), std::string::npos) << log;
  EXPECT_FALSE(std::filesystem::exists(out));
}

}  // namespace
}  // namespace vodom
