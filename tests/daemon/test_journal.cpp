// The snapshot journal: durability format, torn-tail recovery, sequence numbers.
#include <gtest/gtest.h>

#include <boost/crc.hpp>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>

#include "daemon/journal.h"
#include "tests/support/test_support.h"

namespace vodom {
namespace {

Snapshot sample(const std::string& label) {
  Snapshot s;
  s.label = label;
  s.epoch = 1;
  s.frame = 42;
  s.state = "tracking";
  s.T_origin_cam = test::make_pose({0.1, 0.2, -0.3}, {1.5, -0.25, 3.125});
  s.T_scanner = s.T_origin_cam;
  return s;
}

TEST(Journal, RecordsSurviveReopenWithIncreasingSequence) {
  test::TempDir dir;
  {
    Journal j(dir.str());
    EXPECT_EQ(j.append(sample("a")).seq, 1);
    EXPECT_EQ(j.append(sample("b")).seq, 2);
  }
  Journal j(dir.str());
  EXPECT_TRUE(j.recovery_report().empty());
  ASSERT_EQ(j.since(0).size(), 2u);
  EXPECT_EQ(j.since(1).size(), 1u);
  EXPECT_EQ(j.since(0)[1].label, "b");
  EXPECT_LT((j.since(0)[0].T_scanner.matrix() - sample("a").T_scanner.matrix()).cwiseAbs().maxCoeff(), 1e-15);
  EXPECT_EQ(j.append(sample("c")).seq, 3);
}

// A correction is a record of its own: read back onto its snapshot, the
// newest winning, without taking a sequence number.
TEST(Journal, CorrectionsAreReadBackOntoTheirSnapshots) {
  test::TempDir dir;
  const Pose first = test::make_pose({0.0, 0.1, 0.0}, {1.6, -0.2, 3.0});
  const Pose second = test::make_pose({0.0, 0.11, 0.0}, {1.61, -0.2, 3.01});
  {
    Journal j(dir.str());
    j.append(sample("a"));
    j.append(sample("b"));
    EXPECT_THROW(j.correct(7, first, 10.0), std::out_of_range);
    const Snapshot a = j.correct(1, first, 10.0);
    EXPECT_EQ(a.label, "a");
    ASSERT_TRUE(a.T_scanner_corrected);
    j.correct(1, second, 11.0);
    EXPECT_EQ(j.append(sample("c")).seq, 3);
  }
  Journal j(dir.str());
  EXPECT_TRUE(j.recovery_report().empty());
  const std::vector<Snapshot> all = j.since(0);
  ASSERT_EQ(all.size(), 3u);
  ASSERT_TRUE(all[0].T_scanner_corrected);
  EXPECT_LT((all[0].T_scanner_corrected->matrix() - second.matrix()).cwiseAbs().maxCoeff(), 1e-15);
  EXPECT_EQ(all[0].corrected_wall_time_s, 11.0);
  EXPECT_FALSE(all[1].T_scanner_corrected);
  // The original pose stays as it was stored; the thesis' text gives the corrected one.
  EXPECT_LT((all[0].T_scanner.matrix() - sample("a").T_scanner.matrix()).cwiseAbs().maxCoeff(), 1e-15);
  EXPECT_NE(scanner_pose_text({all[0]}, false).find(" 1.61\n"), std::string::npos) << scanner_pose_text({all[0]}, false);
  EXPECT_EQ(j.append(sample("d")).seq, 4);
}

// A record whose checksum holds but which is no record vodomd writes (a
// correction of a snapshot that is not there, fields of the wrong kind) is
// said as such and skipped; the snapshots around it stay.
TEST(Journal, ARecordOfAnotherKindIsSaidAndSkipped) {
  test::TempDir dir;
  std::string path;
  {
    Journal j(dir.str());
    j.append(sample("a"));
    path = j.path();
  }
  auto line = [](const std::string& body) {
    boost::crc_32_type crc;
    crc.process_bytes(body.data(), body.size());
    char head[16];
    std::snprintf(head, sizeof head, "%08x ", crc.checksum());
    return head + body + "\n";
  };
  std::ofstream(path, std::ios::app) << line(R"({"correct":"one","T_scanner":[],"wall_time":1})")
                                     << line(R"({"correct":9,"T_scanner":[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]],"wall_time":1})");
  Journal j(dir.str());
  ASSERT_EQ(j.recovery_report().size(), 2u);
  EXPECT_NE(j.recovery_report()[0].find("record 2 is not a record vodomd writes"), std::string::npos)
      << j.recovery_report()[0];
  EXPECT_NE(j.recovery_report()[1].find("record 3 corrects snapshot 9, which is not in the journal"), std::string::npos)
      << j.recovery_report()[1];
  EXPECT_EQ(j.since(0).size(), 1u);
  EXPECT_EQ(j.append(sample("b")).seq, 2);
}

TEST(Journal, TornTailIsReportedAndCut) {
  test::TempDir dir;
  std::string path;
  {
    Journal j(dir.str());
    j.append(sample("a"));
    j.append(sample("b"));
    path = j.path();
  }
  const auto size = std::filesystem::file_size(path);
  std::ofstream(path, std::ios::app) << "1234abcd {\"seq\":3,\"epo";  // a write cut by a power loss
  {
    Journal j(dir.str());
    ASSERT_EQ(j.recovery_report().size(), 1u);
    EXPECT_NE(j.recovery_report()[0].find("torn"), std::string::npos) << j.recovery_report()[0];
    EXPECT_EQ(j.since(0).size(), 2u);
    EXPECT_EQ(std::filesystem::file_size(path), size);
    EXPECT_EQ(j.append(sample("c")).seq, 3);
  }
  Journal j(dir.str());
  EXPECT_TRUE(j.recovery_report().empty());
  EXPECT_EQ(j.since(0).size(), 3u);
}

TEST(Journal, CorruptRecordIsSkippedAndReported) {
  test::TempDir dir;
  std::string path;
  {
    Journal j(dir.str());
    j.append(sample("a"));
    j.append(sample("b"));
    j.append(sample("c"));
    path = j.path();
  }
  std::fstream f(path, std::ios::in | std::ios::out);
  std::string first;
  std::getline(f, first);
  f.seekp(static_cast<std::streamoff>(first.size() + 30));
  f.put('#');  // a flipped byte inside record 2
  f.close();
  Journal j(dir.str());
  ASSERT_EQ(j.recovery_report().size(), 1u);
  EXPECT_NE(j.recovery_report()[0].find("record 2 fails its checksum"), std::string::npos) << j.recovery_report()[0];
  ASSERT_EQ(j.since(0).size(), 2u);
  EXPECT_EQ(j.append(sample("d")).seq, 4);
}

TEST(Journal, ScannerPoseTextHasFifteenDigits) {
  Snapshot s = sample("x");
  s.seq = 2;
  const std::string text = scanner_pose_text({s}, true);
  EXPECT_EQ(text.rfind("Scan: 2\n", 0), 0u);
  EXPECT_NE(text.find(" 1500\n"), std::string::npos) << text;  // 1.5 m in mm
  EXPECT_NE(text.find("0 0 0 1\n"), std::string::npos);
  char expected[64];
  std::snprintf(expected, sizeof expected, "%.15g", s.T_scanner.matrix()(0, 0));
  EXPECT_EQ(text.substr(8, std::strlen(expected)), expected);
}

TEST(Journal, UnwritableDirectoryIsAClearError) {
  Journal j("/proc/vodom-cannot-be-here");
  const JournalStatus st = j.status();
  EXPECT_FALSE(st.writable);
  EXPECT_NE(st.problem.find("/proc/vodom-cannot-be-here"), std::string::npos) << st.problem;
  try {
    j.append(sample("a"));
    ADD_FAILURE() << "stored where nothing can be";
  } catch (const JournalError& e) {
    EXPECT_NE(std::string(e.what()).find("/proc/vodom-cannot-be-here"), std::string::npos) << e.what();
  }
}

// The disk dies under an append (EIO from write or from fsync), at the
// system-call seam: nothing acknowledged is lost, no half record stays, no
// sequence number is given twice, and appends work again once the disk does.
int failures_left = 0;
int failing_errno = EIO;
ssize_t failing_pwrite(int fd, const void* data, std::size_t n, off_t at) {
  if (failures_left > 0) {
    --failures_left;
    // A dying disk takes part of the record first.
    (void)::pwrite(fd, data, n / 2, at);
    errno = failing_errno;
    return -1;
  }
  return ::pwrite(fd, data, n, at);
}
int failing_fdatasync(int fd) {
  if (failures_left > 0) {
    --failures_left;
    errno = failing_errno;
    return -1;
  }
  return ::fdatasync(fd);
}

TEST(Journal, AnIoErrorAcknowledgesNothingAndLosesNothing) {
  for (const bool in_fsync : {false, true}) {
    SCOPED_TRACE(in_fsync ? "fsync fails" : "write fails");
    test::TempDir dir;
    JournalCalls calls;
    if (in_fsync) {
      calls.fdatasync = failing_fdatasync;
    } else {
      calls.pwrite = failing_pwrite;
    }
    std::vector<std::int64_t> acknowledged;
    {
      Journal j(dir.str(), calls);
      acknowledged.push_back(j.append(sample("a")).seq);
      failures_left = 1;
      EXPECT_THROW(j.append(sample("lost")), JournalError);
      const JournalStatus st = j.status();
      EXPECT_NE(st.problem.find("Input/output error"), std::string::npos) << st.problem;
      EXPECT_EQ(j.since(0).size(), 1u);
      failures_left = 0;
      const Snapshot b = j.append(sample("b"));
      acknowledged.push_back(b.seq);
      EXPECT_GT(b.seq, acknowledged.front());
      EXPECT_TRUE(j.status().problem.empty()) << j.status().problem;
      EXPECT_TRUE(j.status().writable);
    }
    Journal j(dir.str());
    EXPECT_TRUE(j.recovery_report().empty()) << j.recovery_report().front();
    std::vector<std::int64_t> on_disk;
    for (const Snapshot& s : j.since(0)) on_disk.push_back(s.seq);
    EXPECT_EQ(on_disk, acknowledged);
    EXPECT_EQ(j.since(0).back().label, "b");
  }
}

// A revision is a record of its own too: read back onto its snapshot (the
// newest winning), the pose as taken kept as `original`, the site pose
// moving with the scanner pose, the covariance the newest revision's that
// has one; a revision the disk refuses changes nothing.
TEST(Journal, RevisionsAreReadBackWithThePoseAsTaken) {
  test::TempDir dir;
  Snapshot with_site = sample("b");
  with_site.T_site = test::make_pose({0.0, 0.0, 0.5}, {10.0, 20.0, 0.0}) * with_site.T_scanner;
  with_site.segment = 1;
  with_site.keyframe = 17;
  with_site.T_kf_cam = test::make_pose({0.0, 0.01, 0.0}, {0.0, 0.0, 0.2});
  with_site.covariance = Matrix6::Identity() * 4e-6;
  with_site.covariance_kf_cam = Matrix6::Identity() * 1e-8;
  // Stored before its covariance followed the map: the one as taken stays.
  Revision first{2,          test::make_pose({0.1, 0.2, -0.3}, {1.51, -0.25, 3.12}), Pose::Identity(), 0,
                 "relocalized", 300, std::nullopt};
  first.T_scanner = first.T_origin_cam;
  Revision second = first;
  second.T_origin_cam = second.T_scanner = test::make_pose({0.1, 0.21, -0.3}, {1.52, -0.25, 3.11});
  second.reason = "loop_closed";
  second.frame = 410;
  second.covariance = Matrix6::Identity() * 1e-6;
  failures_left = 0;
  JournalCalls calls;
  calls.pwrite = failing_pwrite;
  {
    Journal j(dir.str(), calls);
    j.append(sample("a"));
    j.append(with_site);
    EXPECT_THROW(j.revise({7, Pose::Identity(), Pose::Identity(), 0, "loop_closed", 1, std::nullopt}, 1.0),
                 std::out_of_range);
    const Snapshot once = j.revise(first, 20.0);
    EXPECT_EQ(once.revision, 1);
    EXPECT_EQ(once.segment, 0);
    ASSERT_TRUE(once.covariance);
    EXPECT_EQ(*once.covariance, *with_site.covariance);
    failures_left = 1;
    EXPECT_THROW(j.revise(second, 21.0), JournalError);
    EXPECT_EQ(j.since(0)[1].revision, 1);
    j.revise(second, 22.0);
    EXPECT_EQ(j.append(sample("c")).seq, 3);
  }
  Journal j(dir.str());
  EXPECT_TRUE(j.recovery_report().empty()) << j.recovery_report().front();
  const std::vector<Snapshot> all = j.since(0);
  ASSERT_EQ(all.size(), 3u);
  EXPECT_EQ(all[0].revision, 0);
  EXPECT_FALSE(all[0].original);
  const Snapshot& b = all[1];
  EXPECT_EQ(b.revision, 2);
  EXPECT_EQ(b.revised_reason, "loop_closed");
  EXPECT_EQ(b.revised_frame, 410);
  EXPECT_EQ(b.revised_wall_time_s, 22.0);
  EXPECT_EQ(b.segment, 0);
  EXPECT_EQ(b.keyframe, 17u);
  ASSERT_TRUE(b.T_kf_cam);
  EXPECT_LT((b.T_kf_cam->matrix() - with_site.T_kf_cam->matrix()).cwiseAbs().maxCoeff(), 1e-15);
  EXPECT_LT((b.T_scanner.matrix() - second.T_scanner.matrix()).cwiseAbs().maxCoeff(), 1e-15);
  ASSERT_TRUE(b.covariance && b.original && b.original->covariance && b.covariance_kf_cam);
  EXPECT_EQ(*b.covariance, *second.covariance);
  EXPECT_EQ(*b.original->covariance, *with_site.covariance);
  EXPECT_EQ(*b.covariance_kf_cam, *with_site.covariance_kf_cam);
  EXPECT_EQ(b.original->segment, 1);
  EXPECT_LT((b.original->T_scanner.matrix() - with_site.T_scanner.matrix()).cwiseAbs().maxCoeff(), 1e-15);
  ASSERT_TRUE(b.original->T_site && b.T_site);
  EXPECT_LT((b.original->T_site->matrix() - with_site.T_site->matrix()).cwiseAbs().maxCoeff(), 1e-15);
  // The site origin stays: T_site T_scanner^-1 is the same before and after.
  EXPECT_LT(((*b.T_site * b.T_scanner.inverse(Eigen::Isometry)).matrix() -
             (*with_site.T_site * with_site.T_scanner.inverse(Eigen::Isometry)).matrix())
                .cwiseAbs()
                .maxCoeff(),
            1e-12);
  // As served: the revised pose with the one as taken beside it.
  const nlohmann::json served = to_json(b);
  EXPECT_EQ(served["revision"], 2);
  EXPECT_TRUE(served["joined"].get<bool>());
  EXPECT_EQ(served["original"]["segment"], 1);
  EXPECT_EQ(served["revised"]["reason"], "loop_closed");
  EXPECT_EQ(served["keyframe"]["id"], 17);
  const Snapshot round = snapshot_from_json(served);
  EXPECT_EQ(round.revision, 2);
  ASSERT_TRUE(round.original);
  EXPECT_LT((round.original->T_origin_cam.matrix() - with_site.T_origin_cam.matrix()).cwiseAbs().maxCoeff(), 1e-15);
  ASSERT_TRUE(round.covariance && round.original->covariance && round.covariance_kf_cam);
  EXPECT_LT((*round.covariance - *second.covariance).cwiseAbs().maxCoeff(), 1e-18);
  EXPECT_LT((*round.original->covariance - *with_site.covariance).cwiseAbs().maxCoeff(), 1e-18);
  EXPECT_LT((*round.covariance_kf_cam - *with_site.covariance_kf_cam).cwiseAbs().maxCoeff(), 1e-20);
  // As a journal of protocol 1.6 has it: no covariance with the keyframe or
  // as taken; read as such, the revised covariance kept.
  nlohmann::json older = served;
  older["keyframe"].erase("covariance");
  older["original"].erase("covariance");
  const Snapshot old = snapshot_from_json(older);
  EXPECT_EQ(old.keyframe, 17u);
  EXPECT_FALSE(old.covariance_kf_cam);
  ASSERT_TRUE(old.original && old.covariance);
  EXPECT_FALSE(old.original->covariance);
}

}  // namespace
}  // namespace vodom
