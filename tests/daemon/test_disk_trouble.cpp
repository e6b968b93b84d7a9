// vodomd when its state directory fails: full, read-only, or a journal that
// cannot be opened at start. On real small file systems (a tmpfs with a size
// limit, remounted read-only); the I/O error of a dying disk is injected at
// the journal's system-call seam in test_journal.cpp. In each case: a clear
// `journal_failed` with the reason, nothing acknowledged lost, odometry and
// `pose` go on, `health` shows the problem, and snapshots work again once
// the disk does.
#include <gtest/gtest.h>

#include <filesystem>
#include <string>
#include <vector>

#include "tests/daemon/daemon_harness.h"
#include "tests/support/test_support.h"

namespace vodom {
namespace {
namespace fs = std::filesystem;
using nlohmann::json;

const std::vector<std::string> kStandingRig = {"--source", "synthetic:static", "--set", "synthetic_size=160x128",
                                               "--loop"};

json snapshot(test::LineClient& c, const std::string& label) {
  return c.request(R"({"cmd":"snapshot","wait":false,"scan":")" + label + R"("})", 10);
}

std::vector<int> stored_seqs(test::LineClient& c) {
  const json all = c.request(R"({"cmd":"snapshots"})");
  std::vector<int> seqs;
  if (!all["ok"].get<bool>()) return {-1};
  for (const json& s : all["snapshots"]) seqs.push_back(s["seq"].get<int>());
  return seqs;
}

// Odometry goes on: the frame number advances and the pose is tracked.
void expect_odometry_goes_on(test::LineClient& c) {
  const int frame = c.request(R"({"cmd":"pose"})")["frame"].get<int>();
  const json later = test::wait_for_pose(c, [&](const json& p) { return p["frame"].get<int>() > frame + 3; }, 10);
  EXPECT_EQ(later["state"], "tracking") << later.dump();
}

json journal_health(test::LineClient& c) { return c.request(R"({"cmd":"health"})")["journal"]; }

// A snapshot refused as journal_failed, its message naming `why`.
void expect_refused(test::LineClient& c, const std::string& label, const std::string& why) {
  const json r = snapshot(c, label);
  ASSERT_FALSE(r["ok"].get<bool>()) << r.dump();
  EXPECT_EQ(r["error"]["code"], "journal_failed") << r.dump();
  EXPECT_NE(r["error"]["message"].get<std::string>().find(why), std::string::npos) << r.dump();
}

// Tried again every second by itself: health says writable without a
// snapshot; then the next one is stored with `seq`.
void expect_stored_again(test::LineClient& c, int seq) {
  EXPECT_TRUE(test::wait_until([&] { return journal_health(c)["writable"].get<bool>(); }, 10))
      << journal_health(c).dump();
  EXPECT_TRUE(journal_health(c)["problem"].is_null()) << journal_health(c).dump();
  const json back = snapshot(c, "again");
  ASSERT_TRUE(back["ok"].get<bool>()) << back.dump();
  EXPECT_EQ(back["seq"], seq);
}

void wait_tracking(test::LineClient& c) {
  test::wait_for_pose(c, [](const json& p) { return p["state"] == "tracking"; }, 20);
}

TEST(DiskTrouble, AFullStateDirectoryRefusesSnapshotsUntilThereIsSpace) {
  test::TempDir dir;
  const std::string state = (dir.path() / "state").string();
  test::SmallDisk disk(state, "256k");
  if (!disk.mounted()) GTEST_SKIP() << "needs root to mount a small tmpfs (a real full disk)";
  test::Daemon daemon(state, kStandingRig);
  ASSERT_TRUE(daemon.ready()) << "see " << daemon.log_path();
  test::LineClient c(daemon.unix_socket());
  c.read_json();
  wait_tracking(c);
  ASSERT_TRUE(snapshot(c, "one")["ok"].get<bool>());
  ASSERT_TRUE(snapshot(c, "two")["ok"].get<bool>());

  const std::string filler = disk.fill("filler");
  for (int i = 0; i < 3; ++i) expect_refused(c, "full " + std::to_string(i), "No space left");
  const json h = journal_health(c);
  EXPECT_NE(h["problem"].get<std::string>().find("No space left"), std::string::npos) << h.dump();
  EXPECT_EQ(stored_seqs(c), (std::vector<int>{1, 2}));
  expect_odometry_goes_on(c);

  fs::remove(filler);
  const json back = snapshot(c, "three");
  ASSERT_TRUE(back["ok"].get<bool>()) << back.dump();
  EXPECT_EQ(back["seq"], 3);
  EXPECT_TRUE(journal_health(c)["problem"].is_null()) << journal_health(c).dump();
  EXPECT_EQ(daemon.stop(), 0);

  // What was acknowledged is what a restart finds, and nothing else.
  test::Daemon again(state, kStandingRig);
  ASSERT_TRUE(again.ready()) << "see " << again.log_path();
  test::LineClient c2(again.unix_socket());
  c2.read_json();
  EXPECT_EQ(stored_seqs(c2), (std::vector<int>{1, 2, 3}));
  EXPECT_EQ(again.log_text().find("torn"), std::string::npos) << again.log_text();
  EXPECT_EQ(again.stop(), 0);
}

TEST(DiskTrouble, AReadOnlyStateDirectoryKeepsItsSnapshotsReadable) {
  test::TempDir dir;
  // The journal's file system alone; the sockets stay in the harness' folder.
  const std::string state = (dir.path() / "journal").string();
  test::SmallDisk disk(state, "1m");
  if (!disk.mounted()) GTEST_SKIP() << "needs root to mount a tmpfs and remount it read-only";
  std::vector<std::string> args = kStandingRig;
  args.insert(args.end(), {"--set", "state_dir=" + state});
  {
    test::Daemon daemon((dir.path() / "run").string(), args);
    ASSERT_TRUE(daemon.ready()) << "see " << daemon.log_path();
    test::LineClient c(daemon.unix_socket());
    c.read_json();
    wait_tracking(c);
    ASSERT_TRUE(snapshot(c, "one")["ok"].get<bool>());
    EXPECT_EQ(daemon.stop(), 0);
  }
  // (A file system with a writer cannot be remounted read-only by hand; the
  // kernel does it on errors. The failing write itself is test_journal's.)
  ASSERT_TRUE(disk.remount(true));

  // Started on the read-only directory: it runs, reads its journal, and
  // refuses to store until the directory is writable again.
  test::Daemon daemon((dir.path() / "run").string(), args);
  ASSERT_TRUE(daemon.ready()) << "see " << daemon.log_path();
  test::LineClient c(daemon.unix_socket());
  c.read_json();
  wait_tracking(c);
  EXPECT_NE(daemon.log_text().find("Read-only file system"), std::string::npos) << daemon.log_text();
  const json h = journal_health(c);
  EXPECT_TRUE(h["readable"].get<bool>()) << h.dump();
  EXPECT_FALSE(h["writable"].get<bool>()) << h.dump();
  EXPECT_EQ(h["records"], 1) << h.dump();
  EXPECT_NE(h["problem"].get<std::string>().find("Read-only file system"), std::string::npos) << h.dump();
  EXPECT_EQ(stored_seqs(c), (std::vector<int>{1}));
  expect_refused(c, "read-only", "Read-only file system");
  expect_odometry_goes_on(c);

  ASSERT_TRUE(disk.remount(false));
  expect_stored_again(c, 2);
  EXPECT_EQ(stored_seqs(c), (std::vector<int>{1, 2}));
  EXPECT_EQ(daemon.stop(), 0);
}

TEST(DiskTrouble, AJournalThatCannotBeOpenedAtStartIsNamedAndTriedAgain) {
  test::TempDir dir;
  const fs::path state = dir.path() / "state";
  // Something that is not a journal where the journal belongs.
  fs::create_directories(state / "snapshots.journal");
  test::Daemon daemon(state.string(), kStandingRig);
  ASSERT_TRUE(daemon.ready()) << "see " << daemon.log_path();
  test::LineClient c(daemon.unix_socket());
  c.read_json();
  wait_tracking(c);
  EXPECT_NE(daemon.log_text().find("snapshots.journal"), std::string::npos) << daemon.log_text();
  const json h = journal_health(c);
  EXPECT_FALSE(h["readable"].get<bool>()) << h.dump();
  EXPECT_TRUE(h["records"].is_null()) << h.dump();
  EXPECT_NE(h["problem"].get<std::string>().find("snapshots.journal"), std::string::npos) << h.dump();
  expect_refused(c, "nowhere", "snapshots.journal");
  const json list = c.request(R"({"cmd":"snapshots"})");
  EXPECT_EQ(list["error"]["code"], "journal_failed") << list.dump();
  EXPECT_NE(list["error"]["message"].get<std::string>().find("cannot be read"), std::string::npos) << list.dump();
  expect_odometry_goes_on(c);

  fs::remove(state / "snapshots.journal");
  expect_stored_again(c, 1);
  EXPECT_EQ(stored_seqs(c), (std::vector<int>{1}));
  EXPECT_EQ(daemon.stop(), 0);
}

}  // namespace
}  // namespace vodom
