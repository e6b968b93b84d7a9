// vodomd end to end, as a child process on real loopback sockets and a real
// file system: snapshots at scan stations, SIGKILL durability, hostile
// clients, permissions, the systemd watchdog.
#include <gtest/gtest.h>

#include <sys/stat.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <condition_variable>
#include <mutex>
#include <random>
#include <set>
#include <sstream>
#include <thread>
#include <opencv2/imgcodecs.hpp>

#include "core/calibration.h"
#include "core/metrics.h"
#include "core/keyframe_odometer.h"
#include "drivers/recorded.h"
#include "drivers/synthetic.h"
#include "proto/base64.h"
#include "tests/daemon/daemon_harness.h"
#include "tests/support/test_support.h"

namespace vodom {
namespace {
namespace fs = std::filesystem;
using nlohmann::json;

using test::pose_of;

// Every stored snapshot, page by page.
json all_snapshots(test::LineClient& c) {
  json out = json::array();
  long long since = 0;
  for (;;) {
    const json page = c.request(R"({"cmd":"snapshots","since":)" + std::to_string(since) + "}", 10);
    if (page.is_null() || !page["ok"].get<bool>()) return nullptr;
    for (const auto& s : page["snapshots"]) out.push_back(s);
    since = page["last_seq"].get<long long>();
    if (!page["more"].get<bool>()) return out;
  }
}

TEST(Vodomd, SnapshotsAtStationsMatchTheOdometerAndGroundTruth) {
  test::TempDir dir;
  const std::string seq = (dir.path() / "stations").string();
  synth::SyntheticSource source(test::small_options("stations", 130));
  synth::write_sequence(source, seq);

  // The same odometer offline, frame by frame, for comparison.
  std::vector<Pose> offline;
  {
    auto replay = open_sequence(seq);
    KeyframeOdometer odometer(replay->calibration(), KeyframeParams{});  // vodomd's default profile
    while (auto f = replay->next()) offline.push_back(odometer.process(*f).T_origin_cam);
  }
  const Trajectory gt = *source.groundtruth();

  test::Daemon daemon((dir.path() / "state").string(), {"--source", seq, "--realtime"});
  ASSERT_TRUE(daemon.ready()) << "see " << daemon.log_path();
  test::LineClient client(daemon.unix_socket());
  ASSERT_EQ(client.read_json()["class"], "version");

  // Stations: 30 of every 90 units standing (see the scenario); aim at the middle.
  std::vector<int> station_frames;
  for (int k = 0; k < 5; ++k) station_frames.push_back(static_cast<int>((90.0 * k + 15.0) / 390.0 * 129.0 + 0.5));
  std::vector<std::pair<int, json>> taken;
  for (int target : station_frames) {
    const json pose = test::wait_for_pose(client, [&](const json& p) { return p["frame"].get<int>() >= target; }, 20);
    ASSERT_GE(pose["frame"].get<int>(), target);
    const json reply = client.request(R"({"cmd":"snapshot","wait":false,"scan":"station )" + std::to_string(target) + R"(","id":5})");
    ASSERT_TRUE(reply["ok"].get<bool>()) << reply.dump();
    EXPECT_EQ(reply["id"], 5);
    taken.emplace_back(reply["frame"].get<int>(), reply);
  }
  ASSERT_EQ(taken.size(), 5u);

  const json all = client.request(R"({"cmd":"snapshots"})");
  ASSERT_EQ(all["snapshots"].size(), 5u);
  for (std::size_t i = 0; i < taken.size(); ++i) {
    const json& s = all["snapshots"][i];
    const int frame = s["frame"].get<int>();
    EXPECT_EQ(s["seq"].get<int>(), static_cast<int>(i) + 1);
    // Exactly what the odometer computes for that frame...
    const Pose T = pose_of(s["T"]);
    EXPECT_LT((T.matrix() - offline[static_cast<std::size_t>(frame)].matrix()).cwiseAbs().maxCoeff(), 1e-9) << frame;
    // ...and near the truth (a loose bound: it catches a broken pipeline).
    const Pose truth = gt.front().T.inverse() * gt[static_cast<std::size_t>(frame)].T;
    // (At 320x256 and three times the scenario's speed.)
    EXPECT_LT((T.translation() - truth.translation()).norm(), 0.15 * 4.5 * static_cast<double>(i) + 0.05) << frame;
  }

  // ScannerPose.txt parses back to the same matrices (millimetres).
  const json text = client.request(R"({"cmd":"snapshots","format":"text"})");
  std::istringstream in(text["text"].get<std::string>());
  for (std::size_t i = 0; i < 5; ++i) {
    std::string word;
    int n = 0;
    in >> word >> n;
    EXPECT_EQ(word, "Scan:");
    EXPECT_EQ(n, static_cast<int>(i) + 1);
    const Pose T = pose_of(all["snapshots"][i]["T_scanner"]);
    for (int r = 0; r < 4; ++r)
      for (int c = 0; c < 4; ++c) {
        double v = 0;
        in >> v;
        const double expected = (c == 3 && r < 3) ? 1000.0 * T.matrix()(r, c) : T.matrix()(r, c);
        EXPECT_NEAR(v, expected, 1e-9 * std::max(1.0, std::abs(expected)));
      }
  }
  EXPECT_EQ(daemon.stop(), 0);
}

TEST(Vodomd, SigkillNeverLosesAnAcknowledgedSnapshot) {
  test::TempDir dir;
  const std::string state = (dir.path() / "state").string();
  std::mt19937 rng(17);
  std::uniform_int_distribution<int> delay_ms(30, 400);
  std::set<long long> acknowledged;
  const int kills = 25;
  int survived = 0;
  for (int round = 0; round < kills; ++round) {
    test::Daemon daemon(state, {"--source", "synthetic:static", "--set", "synthetic_size=160x128", "--loop"});
    ASSERT_TRUE(daemon.ready()) << "round " << round;
    // Every snapshot acknowledged before this start must be there, intact.
    {
      test::LineClient c(daemon.port());
      c.read_json();
      const json list = all_snapshots(c);
      ASSERT_FALSE(list.is_null()) << "round " << round << "\n" << daemon.log_text();
      std::set<long long> present;
      long long previous = 0;
      for (const auto& s : list) {
        const long long seq = s["seq"].get<long long>();
        EXPECT_GT(seq, previous) << "sequence numbers must increase";
        previous = seq;
        present.insert(seq);
        EXPECT_EQ(s["T"].size(), 4u);
      }
      for (long long seq : acknowledged) EXPECT_TRUE(present.count(seq)) << "lost snapshot " << seq << " in round " << round;
    }
    test::LineClient c(daemon.unix_socket());
    c.read_json();
    test::wait_for_pose(c, [](const json& p) { return p["state"] == "tracking"; }, 10);
    // The kill falls at a random time after the round's first acknowledgement (up to 10 s for it: a slow
    // machine, or a sanitized build, takes a while to have the still frames a snapshot at rest needs), so
    // every round kills the daemon while it is storing, however fast the machine.
    std::atomic<bool> stop{false};
    std::mutex first_mutex;
    std::condition_variable first_told;
    bool first = false;
    const int delay = delay_ms(rng);
    std::thread killer([&] {
      {
        std::unique_lock lock(first_mutex);
        first_told.wait_for(lock, std::chrono::seconds(10), [&] { return first; });
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(delay));
      daemon.kill_hard();
      stop = true;
    });
    int round_acknowledged = 0;
    while (!stop) {
      if (!c.send_raw("{\"cmd\":\"snapshot\",\"scan\":\"r" + std::to_string(round) + "\"}\n")) break;
      const json reply = c.read_json(12);
      if (reply.is_null()) break;
      if (reply["ok"].get<bool>()) {
        acknowledged.insert(reply["seq"].get<long long>());
        if (++round_acknowledged == 1) {
          std::lock_guard lock(first_mutex);
          first = true;
          first_told.notify_one();
        }
      }
    }
    killer.join();
    EXPECT_GT(round_acknowledged, 0) << "round " << round << ": no snapshot acknowledged before the kill";
    ++survived;
  }
  // A final start shows everything.
  test::Daemon daemon(state, {"--source", "synthetic:static", "--set", "synthetic_size=160x128"});
  ASSERT_TRUE(daemon.ready());
  test::LineClient c(daemon.port());
  c.read_json();
  const json list = all_snapshots(c);
  ASSERT_FALSE(list.is_null());
  std::set<long long> present;
  for (const auto& s : list) present.insert(s["seq"].get<long long>());
  for (long long seq : acknowledged) EXPECT_TRUE(present.count(seq)) << "lost snapshot " << seq;
  EXPECT_GT(acknowledged.size(), 50u);
  std::printf("[ figures  ] %d SIGKILLs survived, %zu acknowledged snapshots all present\n", survived, acknowledged.size());
  ::testing::Test::RecordProperty("kills_survived", survived);
}

// A rig knocked after its calibration (the right camera turned 0.2 degrees
// about its x axis): health says so, with what to do, and the log once.
TEST(Vodomd, HealthSaysWhenTheCamerasRowsNoLongerAgree) {
  test::TempDir dir;
  const std::string seq = (dir.path() / "knocked").string();
  synth::SynthOptions o = test::small_options("line", 30);
  o.rig.misalign_deg = cv::Vec3d(0.2, 0, 0);
  synth::SyntheticSource source(o);
  synth::write_sequence(source, seq);
  test::Daemon daemon((dir.path() / "state").string(), {"--source", seq});
  ASSERT_TRUE(daemon.ready()) << daemon.log_text();
  test::LineClient c(daemon.unix_socket());
  c.read_json();
  json health;
  ASSERT_TRUE(test::wait_until([&] { return (health = c.request("health"))["pipeline"]["source_ended"] == true; }, 60))
      << health.dump();
  const json& stereo = health["stereo"];
  ASSERT_TRUE(stereo["rows"].is_object()) << stereo.dump();
  // f * 0.2 degrees at this size: 194 px * 0.00349 = 0.68 px, all over the image.
  EXPECT_NEAR(std::abs(stereo["rows"]["offset_px"].get<double>()), 0.68, 0.1) << stereo.dump();
  EXPECT_GT(stereo["rows"]["matches"].get<int>(), 100) << stereo.dump();
  ASSERT_TRUE(stereo["problem"].is_string()) << stereo.dump();
  EXPECT_NE(stereo["problem"].get<std::string>().find("calibrate again"), std::string::npos) << stereo.dump();
  EXPECT_EQ(health["state"], "tracking") << "the odometer goes on";
  std::printf("[ figures  ] knocked 0.2 deg about x: health says %s\n", stereo["problem"].get<std::string>().c_str());
  const std::string log = daemon.log_text();
  const std::size_t said = log.find("the cameras' rows differ by");
  EXPECT_NE(said, std::string::npos) << log;
  EXPECT_EQ(log.find("the cameras' rows differ by", said + 1), std::string::npos) << "said once:\n" << log;
  EXPECT_EQ(daemon.stop(), 0);
}

TEST(Vodomd, HostileClientsNeitherCrashNorDisturbOthers) {
  test::TempDir dir;
  test::Daemon daemon((dir.path() / "state").string(),
                      {"--source", "synthetic:static", "--set", "synthetic_size=160x128", "--loop", "--set",
                       "max_clients=300", "--set", "max_output_bytes=65536", "--set", "max_line_bytes=4096"});
  ASSERT_TRUE(daemon.ready());
  test::LineClient good(daemon.port());
  good.read_json();
  auto frames = [&] { return good.request("health")["pipeline"]["frames_processed"].get<long long>(); };

  {
    test::LineClient c(daemon.port());
    c.read_json();
    EXPECT_EQ(c.request("{\"cmd\":\"pose\"")["error"]["code"], "invalid_json");
    EXPECT_EQ(c.request(R"({"cmd":"fly","id":3})")["error"]["code"], "unknown_command");
    const json wrong = c.request(R"({"cmd":"watch","rate":"fast","id":"x"})");
    EXPECT_EQ(wrong["error"]["code"], "bad_argument");
    EXPECT_EQ(wrong["id"], "x");
    EXPECT_EQ(c.request(R"({"cmd":5})")["error"]["code"], "bad_argument");
    EXPECT_EQ(c.request(R"([1,2,3])")["error"]["code"], "not_an_object");
    EXPECT_EQ(c.request("pose")["class"], "pose");  // still usable
  }
  {
    // Random binary, then a normal request on the same connection.
    test::LineClient c(daemon.port());
    c.read_json();
    std::mt19937 rng(3);
    std::string garbage(2000, '\0');
    for (char& ch : garbage) ch = static_cast<char>(rng() % 256);
    for (char& ch : garbage)
      if (ch == '\n') ch = 'x';
    const json reply = c.request(garbage);
    EXPECT_FALSE(reply["ok"].get<bool>());
    EXPECT_EQ(c.request("version")["class"], "version");
  }
  {
    // A 10 MB line without a newline: an error, then the connection closes.
    test::LineClient c(daemon.port());
    c.read_json();
    c.send_raw(std::string(10 << 20, 'a'));
    const json reply = c.read_json();
    EXPECT_EQ(reply["error"]["code"], "line_too_long");
    EXPECT_TRUE(c.closed_by_peer(5));
  }
  {
    // A client that watches at full rate and never reads is dropped; the
    // odometry loop goes on meanwhile and other clients are served.
    test::LineClient lazy(daemon.port(), "", 4096);
    lazy.send_raw("{\"cmd\":\"watch\",\"enable\":true,\"rate\":100}\n");
    const long long before = frames();
    EXPECT_TRUE(test::wait_until([&] { return frames() > before + 20; }, 30))
        << "the odometry loop must not wait for a client";
    EXPECT_EQ(good.request("pose")["class"], "pose");
    // Dropped by the daemon (its count of clients says so while this one
    // still reads nothing), then closed once what was sent has been read.
    EXPECT_TRUE(test::wait_until([&] { return good.request("health")["clients"] == 1; }, 60))
        << "a client that never reads must be dropped";
    EXPECT_TRUE(lazy.closed_by_peer(30));
  }
  {
    // 200 simultaneous connections, each served.
    std::vector<std::unique_ptr<test::LineClient>> many;
    for (int i = 0; i < 200; ++i) many.push_back(std::make_unique<test::LineClient>(daemon.port()));
    int served = 0;
    for (auto& c : many) {
      c->read_json();
      served += c->request("pose")["class"] == "pose";
    }
    EXPECT_EQ(served, 200);
  }
  {
    // Leaving in the middle of a large reply.
    for (int i = 0; i < 5; ++i) {
      test::LineClient c(daemon.port());
      c.send_raw("{\"cmd\":\"view\"}\n");
    }
    // Every one of them is gone once its reply had nowhere to go.
    EXPECT_TRUE(test::wait_until([&] { return good.request("health")["clients"] == 1; }, 30))
        << good.request("health").dump();
  }
  EXPECT_EQ(good.request("pose")["class"], "pose");
  EXPECT_TRUE(daemon.running());
  EXPECT_EQ(daemon.stop(), 0);
}

TEST(Vodomd, PipelinedRequestsAreAnsweredInOrderAndSeeTheOnesBefore) {
  // What netcat sends when a person pastes lines or a script writes them
  // without ids: each reply must be the answer to its line, in order, and
  // each request must see the effect of the ones before it. (Twenty control
  // commands in a second or two: without the rate limit.)
  test::TempDir dir;
  test::Daemon daemon((dir.path() / "state").string(), {"--source", "synthetic:static", "--set",
                                                        "synthetic_size=160x128", "--loop", "--set", "control_per_s=0"});
  ASSERT_TRUE(daemon.ready());
  test::LineClient c(daemon.port());
  c.read_json();
  test::wait_for_pose(c, [](const json& p) { return p["state"] == "tracking"; }, 20);
  for (int round = 0; round < 10; ++round) {
    const std::string label = "nave west " + std::to_string(round);
    ASSERT_TRUE(c.send_raw("pose\nsnapshot " + label + "\nsnapshots\nhelp\nreset\npose\nview\nversion\n"));
    std::vector<json> replies;
    for (int i = 0; i < 8; ++i) {
      replies.push_back(c.read_json(10));
      ASSERT_FALSE(replies.back().is_null()) << "round " << round << ": reply " << i << " missing";
    }
    const std::vector<std::string> classes = {"pose",  "snapshot", "snapshots", "help",
                                              "reset", "pose",     "view",      "version"};
    for (std::size_t i = 0; i < classes.size(); ++i) {
      EXPECT_EQ(replies[i]["class"], classes[i]) << "round " << round << " reply " << i << ": "
                                                 << replies[i].dump().substr(0, 200);
    }
    ASSERT_TRUE(replies[1]["ok"].get<bool>()) << replies[1].dump();
    EXPECT_EQ(replies[1]["scan"], label);
    // The list sent after the snapshot holds it.
    const json& list = replies[2]["snapshots"];
    ASSERT_FALSE(list.empty()) << "round " << round << ": the snapshot before is not in the list";
    EXPECT_EQ(list.back()["seq"], replies[1]["seq"]);
    EXPECT_EQ(list.back()["scan"], label);
    // The pose after the reset is in the new epoch.
    EXPECT_EQ(replies[5]["epoch"], replies[4]["epoch"]) << replies[5].dump();
    EXPECT_GT(replies[4]["epoch"].get<long long>(), replies[0]["epoch"].get<long long>());
  }
  // JSON requests with ids, pipelined: the ids come back in order.
  std::string batch;
  for (int id = 1; id <= 12; ++id) {
    const char* cmd = id % 3 == 0 ? "snapshot" : id % 3 == 1 ? "snapshots" : "view";
    batch += "{\"cmd\":\"" + std::string(cmd) + "\",\"id\":" + std::to_string(id) + "}\n";
  }
  ASSERT_TRUE(c.send_raw(batch));
  for (int id = 1; id <= 12; ++id) {
    const json r = c.read_json(10);
    ASSERT_FALSE(r.is_null()) << "id " << id;
    EXPECT_EQ(r["id"], id) << r.dump().substr(0, 200);
  }
  EXPECT_EQ(daemon.stop(), 0);
}

TEST(Vodomd, ControlCommandsOnlyFromAllowedAddresses) {
  test::TempDir dir;
  test::Daemon daemon((dir.path() / "state").string(),
                      {"--source", "synthetic:static", "--set", "synthetic_size=160x128", "--loop", "--set",
                       "allow=127.0.0.1/32"});
  ASSERT_TRUE(daemon.ready());
  test::LineClient local(daemon.port());
  local.read_json();
  test::wait_for_pose(local, [](const json& p) { return p["state"] == "tracking"; }, 10);

  test::LineClient outsider(daemon.port(), "127.0.0.2");
  outsider.read_json();
  EXPECT_EQ(outsider.request("pose")["class"], "pose");
  EXPECT_EQ(outsider.request("health")["class"], "health");
  EXPECT_EQ(outsider.request("snapshot")["error"]["code"], "forbidden");
  EXPECT_EQ(outsider.request("reset")["error"]["code"], "forbidden");

  EXPECT_TRUE(local.request("snapshot allowed")["ok"].get<bool>());
  test::LineClient unix_client(daemon.unix_socket());
  unix_client.read_json();
  EXPECT_TRUE(unix_client.request("snapshot")["ok"].get<bool>());
  EXPECT_EQ(daemon.stop(), 0);
}

TEST(Vodomd, TokenGuardsControlCommands) {
  test::TempDir dir;
  test::Daemon daemon((dir.path() / "state").string(),
                      {"--source", "synthetic:static", "--set", "synthetic_size=160x128", "--loop", "--set", "token=s3cret"});
  ASSERT_TRUE(daemon.ready());
  test::LineClient c(daemon.port());
  c.read_json();
  test::wait_for_pose(c, [](const json& p) { return p["state"] == "tracking"; }, 10);
  EXPECT_EQ(c.request(R"({"cmd":"reset"})")["error"]["code"], "forbidden");
  EXPECT_EQ(c.request(R"({"cmd":"reset","token":"wrong"})")["error"]["code"], "forbidden");
  const json ok = c.request(R"({"cmd":"reset","token":"s3cret"})");
  EXPECT_TRUE(ok["ok"].get<bool>()) << ok.dump();
}

// Guessing the token, or flooding control commands, from one address: a
// burst, then a steady rate, across reconnections; local clients unlimited.
TEST(Vodomd, ControlCommandsAreRateLimitedPerAddress) {
  test::TempDir dir;
  test::Daemon daemon((dir.path() / "state").string(),
                      {"--source", "synthetic:static", "--set", "synthetic_size=160x128", "--loop", "--set",
                       "token=s3cret", "--set", "control_burst=5", "--set", "control_per_s=2"});
  ASSERT_TRUE(daemon.ready());
  int forbidden = 0, limited = 0;
  json refusal;
  const auto start = std::chrono::steady_clock::now();
  for (int connection = 0; connection < 3; ++connection) {
    test::LineClient c(daemon.port());
    c.read_json();
    for (int i = 0; i < 4; ++i) {
      const json r = c.request(R"({"cmd":"reset","token":"guess)" + std::to_string(4 * connection + i) + R"("})");
      const std::string code = r["error"]["code"].get<std::string>();
      forbidden += code == "forbidden";
      if (code == "rate_limited") {
        ++limited;
        refusal = r;
      }
    }
  }
  // 5 at once, and what 2 a second refilled while the loop ran.
  const double took_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  EXPECT_GE(forbidden, 5);
  EXPECT_LE(forbidden, 5 + static_cast<int>(2 * took_s) + 1) << "refills faster than control_per_s; took " << took_s;
  EXPECT_EQ(forbidden + limited, 12);
  ASSERT_FALSE(refusal.is_null());
  EXPECT_NE(refusal["error"]["message"].get<std::string>().find("127.0.0.1"), std::string::npos) << refusal.dump();
  EXPECT_GT(refusal["error"]["retry_after_s"].get<double>(), 0.0);
  EXPECT_LE(refusal["error"]["retry_after_s"].get<double>(), 0.5);
  // Even the right token waits its turn...
  test::LineClient c(daemon.port());
  c.read_json();
  std::this_thread::sleep_for(std::chrono::milliseconds(600));
  const json ok = c.request(R"({"cmd":"reset","token":"s3cret"})");
  EXPECT_TRUE(ok["ok"].get<bool>()) << ok.dump();
  // ...while the Unix socket's clients are the box's own and never wait.
  test::LineClient local(daemon.unix_socket());
  local.read_json();
  for (int i = 0; i < 12; ++i)
    EXPECT_TRUE(local.request(R"({"cmd":"reset","token":"s3cret"})")["ok"].get<bool>()) << i;
  EXPECT_EQ(daemon.stop(), 0);
}

TEST(Vodomd, SnapshotIsRefusedWhenNotTracking) {
  test::TempDir dir;
  // Source that never delivers a frame: an empty-looking replay is an error,
  // so use a sequence whose images cannot be read.
  const fs::path seq = dir.path() / "broken";
  synth::SyntheticSource source(test::small_options("static", 3, {160, 128}));
  synth::write_sequence(source, seq.string());
  for (const char* side : {"left", "right"})
    for (int i = 0; i < 3; ++i) std::ofstream(seq / side / ("00000" + std::to_string(i) + ".png")) << "broken";
  test::Daemon daemon((dir.path() / "state").string(), {"--source", seq.string()});
  ASSERT_TRUE(daemon.ready());
  test::LineClient c(daemon.unix_socket());
  c.read_json();
  EXPECT_EQ(c.request("pose")["state"], "no_camera");
  const json refused = c.request("snapshot");
  EXPECT_EQ(refused["error"]["code"], "not_tracking");
  EXPECT_EQ(refused["error"]["state"], "no_camera");
  json h;
  EXPECT_TRUE(test::wait_until([&] { return !(h = c.request("health"))["errors"].empty(); }, 10)) << h.dump();
  ASSERT_FALSE(h["errors"].empty()) << h.dump();
  EXPECT_NE(h["errors"][0].get<std::string>().find("cannot read"), std::string::npos) << h.dump();
  EXPECT_EQ(h["state"], "no_camera");
  EXPECT_EQ(c.request("snapshots")["snapshots"].size(), 0u);
}

TEST(Vodomd, WatchdogWhileProgressingAndSilenceWhenTheSourceStalls) {
  test::TempDir dir;
  // A replay whose sixth image is a FIFO: reading it blocks forever, like a hung device.
  const fs::path seq = dir.path() / "stall";
  synth::SyntheticSource source(test::small_options("static", 40, {160, 128}));
  synth::write_sequence(source, seq.string());
  fs::remove(seq / "left" / "000005.png");
  ASSERT_EQ(::mkfifo((seq / "left" / "000005.png").c_str(), 0644), 0);

  test::Daemon daemon((dir.path() / "state").string(),
                      {"--source", seq.string(), "--realtime", "--set", "stall_timeout_s=0.5"}, 0.2);
  ASSERT_TRUE(daemon.ready());
  // Five frames at 20 Hz, then the stall: a watchdog ping while frames
  // come, then the status says why and the pings stop.
  bool saw_watchdog = false, saw_stall_status = false;
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(20);
  while (!saw_stall_status && std::chrono::steady_clock::now() < deadline) {
    for (const std::string& m : daemon.notifications(0.05)) {
      if (m.find("WATCHDOG=1") != std::string::npos) saw_watchdog = true;
      if (m.find("STATUS=stalled") != std::string::npos) saw_stall_status = true;
    }
  }
  ASSERT_TRUE(saw_stall_status) << daemon.log_text();
  EXPECT_TRUE(saw_watchdog);
  // While stalled, clients are still served, and no ping comes: for ten
  // watchdog periods (0.1 s) and the requests below, until the source moves again.
  for (const std::string& m : daemon.notifications(1.0)) {
    EXPECT_EQ(m.find("WATCHDOG=1"), std::string::npos) << "a watchdog ping while stalled: " << m;
  }
  test::LineClient c(daemon.port());
  c.read_json();
  const json pose = c.request("pose");
  EXPECT_EQ(pose["class"], "pose");
  EXPECT_EQ(pose["state"], "no_camera") << pose.dump();
  for (const std::string& m : daemon.notifications(0)) {
    EXPECT_EQ(m.find("WATCHDOG=1"), std::string::npos) << "a watchdog ping while stalled: " << m;
  }
  // The hung read returns (an unreadable image, skipped): progress, and the pings resume.
  std::thread([p = (seq / "left" / "000005.png").string()] { std::ofstream(p) << "x"; }).detach();
  bool resumed = false;
  const auto resume_deadline = std::chrono::steady_clock::now() + std::chrono::seconds(20);
  while (!resumed && std::chrono::steady_clock::now() < resume_deadline) {
    for (const std::string& m : daemon.notifications(0.05)) resumed |= m.find("WATCHDOG=1") != std::string::npos;
  }
  EXPECT_TRUE(resumed) << "no watchdog ping after the source moved again\n" << daemon.log_text();
  EXPECT_EQ(daemon.stop(), 0);
}

TEST(Vodomd, WatchAndView) {
  test::TempDir dir;
  test::Daemon daemon((dir.path() / "state").string(),
                      {"--source", "synthetic:static", "--set", "synthetic_size=320x256", "--loop", "--realtime"});
  ASSERT_TRUE(daemon.ready());
  test::LineClient c(daemon.port());
  c.read_json();
  test::wait_for_pose(c, [](const json& p) { return p["state"] == "tracking"; }, 10);

  // watch: pose reports at the asked rate (never faster: they are paced by
  // a timer), until switched off.
  const auto start = std::chrono::steady_clock::now();
  EXPECT_EQ(c.request("{\"cmd\":\"watch\",\"enable\":true,\"rate\":20}")["class"], "watch");
  for (int reports = 0; reports < 10;) {
    const json r = c.read_json(2);
    ASSERT_FALSE(r.is_null()) << "no pose report within 2 s";
    ASSERT_EQ(r["class"], "pose") << r.dump();
    EXPECT_TRUE(r["T"].is_array());
    ++reports;
  }
  EXPECT_GE(std::chrono::steady_clock::now() - start, std::chrono::milliseconds(500)) << "faster than 20 Hz";
  // Switched off: the reply says so, and after it comes no report.
  c.send_raw("watch off\n");
  for (;;) {
    const json r = c.read_json(2);
    ASSERT_FALSE(r.is_null()) << "no reply to 'watch off'";
    if (r["class"] == "watch") {
      EXPECT_FALSE(r["enable"].get<bool>());
      break;
    }
    ASSERT_EQ(r["class"], "pose");
  }
  EXPECT_EQ(c.request("version")["class"], "version") << "a pose report after 'watch off'";

  // view: a JPEG of the rectified left image with the features drawn.
  const json view = c.request("view");
  ASSERT_EQ(view["class"], "view") << view.dump().substr(0, 200);
  const cv::Mat image = cv::imdecode(proto::base64_decode(view["data"].get<std::string>()).value(), cv::IMREAD_COLOR);
  ASSERT_FALSE(image.empty());
  EXPECT_EQ(image.cols, view["width"].get<int>());
  EXPECT_GT(view["features"].get<int>(), 100);
  std::string out;
  const std::string jpg = (dir.path() / "view.jpg").string();
  ASSERT_EQ(test::run_command(test::binary("vodom").string() + " view --port " + std::to_string(daemon.port()) +
                                  " --out " + jpg + " 2>&1", &out), 0) << out;
  EXPECT_FALSE(cv::imread(jpg).empty());

  EXPECT_EQ(daemon.stop(), 0);
}

TEST(Vodomd, BusyAndIdleClientsAreToldWhyAndClosed) {
  test::TempDir dir;
  test::Daemon daemon((dir.path() / "state").string(),
                      {"--source", "synthetic:static", "--set", "synthetic_size=160x128", "--loop", "--set",
                       "idle_timeout_s=3", "--set", "max_clients=3"});
  ASSERT_TRUE(daemon.ready());
  // Busy: a fourth client is told so and closed; the others stay.
  const auto connected = std::chrono::steady_clock::now();
  test::LineClient c1(daemon.port()), c2(daemon.port()), c3(daemon.port());
  for (test::LineClient* c : {&c1, &c2, &c3}) ASSERT_EQ(c->read_json()["class"], "version");
  test::LineClient c4(daemon.port());
  const json busy = c4.read_json();
  EXPECT_EQ(busy["error"]["code"], "busy") << busy.dump();
  EXPECT_TRUE(c4.closed_by_peer(5));
  EXPECT_EQ(c1.request("pose")["class"], "pose");
  // Idle: a client that says nothing is told after idle_timeout_s, then
  // closed; one that watches is never idle.
  EXPECT_EQ(c3.request("{\"cmd\":\"watch\",\"enable\":true,\"rate\":5}")["class"], "watch");
  const json idle = c2.read_json(20);
  EXPECT_EQ(idle["error"]["code"], "idle_timeout") << idle.dump();
  EXPECT_GE(std::chrono::steady_clock::now() - connected, std::chrono::milliseconds(2900)) << "closed too early";
  EXPECT_TRUE(c2.closed_by_peer(5));
  for (int i = 0; i < 20; ++i) {
    const json report = c3.read_json(5);
    ASSERT_EQ(report["class"], "pose") << "the watching client was closed: " << report.dump();
  }
  EXPECT_EQ(daemon.stop(), 0);
}

TEST(Vodomd, ScannerPoseGoesThroughTheAlignment) {
  test::TempDir dir;
  StereoAlignment alignment;
  alignment.T_odometer_scanner = test::make_pose({0.1, -0.3, 0.2}, {0.05, -0.25, 0.1});
  alignment.T_scanner_odometer = alignment.T_odometer_scanner.inverse();
  const std::string align_file = (dir.path() / "stereoAlign.yml").string();
  save_stereo_alignment(align_file, alignment, LengthUnit::mm);
  test::Daemon daemon((dir.path() / "state").string(),
                      {"--source", "synthetic:line", "--set", "synthetic_size=160x128", "--set",
                       "alignment=" + align_file, "--set", "snapshot_units=m"});
  ASSERT_TRUE(daemon.ready()) << daemon.log_text();
  test::LineClient c(daemon.unix_socket());
  c.read_json();
  const json pose = test::wait_for_pose(c, [](const json& p) { return p["frame"].get<int>() > 10; }, 20);
  const Pose T = pose_of(pose["T"]), T_scanner = pose_of(pose["T_scanner"]);
  const Pose expected = alignment.T_scanner_odometer * T * alignment.T_odometer_scanner;
  EXPECT_LT((T_scanner.matrix() - expected.matrix()).cwiseAbs().maxCoeff(), 1e-9);
  EXPECT_GT(T.translation().norm(), 0.1);
  const Eigen::Vector3d position(pose["position"][0].get<double>(), pose["position"][1].get<double>(),
                                 pose["position"][2].get<double>());
  EXPECT_LT((position - T_scanner.translation()).norm(), 1e-9);
  // Snapshots export the scanner pose, here in metres.
  const json snap = c.request(R"({"cmd":"snapshot","wait":false})");  // the rig is walking
  ASSERT_TRUE(snap["ok"].get<bool>()) << snap.dump();
  const json text = c.request(R"({"cmd":"snapshots","format":"text"})");
  EXPECT_EQ(text["units"], "m");
  std::istringstream in(text["text"].get<std::string>());
  std::string word;
  int n = 0;
  in >> word >> n;
  const Pose stored = pose_of(snap["T_scanner"]);
  for (int r = 0; r < 4; ++r)
    for (int col = 0; col < 4; ++col) {
      double v = 0;
      in >> v;
      EXPECT_NEAR(v, stored.matrix()(r, col), 1e-12 * std::max(1.0, std::abs(v)));
    }
}

TEST(Vodomd, ConfigErrorsNameTheKey) {
  test::TempDir dir;
  const std::string conf = (dir.path() / "vodomd.conf").string();
  std::ofstream(conf) << "# comment\nsource = synthetic:static\nlisten_port = 9\n";
  std::string out;
  EXPECT_EQ(test::run_command(test::binary("vodomd").string() + " --config " + conf + " 2>&1", &out), 2);
  EXPECT_NE(out.find("vodomd.conf:3: unknown key 'listen_port'"), std::string::npos) << out;
  std::ofstream(conf) << "max_clients = many\n";
  EXPECT_EQ(test::run_command(test::binary("vodomd").string() + " --config " + conf + " 2>&1", &out), 2);
  EXPECT_NE(out.find("key 'max_clients'"), std::string::npos) << out;
  EXPECT_EQ(test::run_command(test::binary("vodomd").string() + " --source /nonexistent --state-dir " + dir.str() +
                                  "/s --unix-socket '' --listen 127.0.0.1:0 2>&1",
                              &out),
            1);
  EXPECT_NE(out.find("/nonexistent: folder not found"), std::string::npos) << out;
}

// The lenses covered at a station and again while walking on (`blackout`,
// 320x256, replayed at its 20 fps): while blind a snapshot is refused,
// watchers hear of each relocalization, the station's snapshot after its
// cover agrees with the one before, and the next station's is where the rig
// is, not where the odometer went blind.
// A rendered scenario at 320x256 replayed by vodomd at its own rate, with
// a client and a watcher at 20 Hz whose stream is read as it comes: the
// poses say where the replay is, and the events are kept.
struct Replay {
  test::TempDir dir;
  synth::SyntheticSource source;
  std::unique_ptr<test::Daemon> daemon;
  std::unique_ptr<test::LineClient> client, watcher;
  std::vector<json> events;

  explicit Replay(const std::string& scenario) : source(test::small_options(scenario, 0, {320, 256})) {
    const std::string seq = (dir.path() / scenario).string();
    synth::write_sequence(source, seq);
    daemon = std::make_unique<test::Daemon>((dir.path() / "state").string(),
                                            std::vector<std::string>{"--source", seq, "--realtime"});
  }
  // Call once, under ASSERT_NO_FATAL_FAILURE.
  void connect() {
    ASSERT_TRUE(daemon->ready()) << daemon->log_text();
    client = std::make_unique<test::LineClient>(daemon->unix_socket());
    watcher = std::make_unique<test::LineClient>(daemon->unix_socket());
    client->read_json();
    watcher->read_json();
    ASSERT_TRUE(watcher->request(R"({"cmd":"watch","enable":true,"rate":20})")["ok"].get<bool>());
  }
  void reach(int frame) {
    for (int n = 0; n < 3000; ++n) {
      const json j = watcher->read_json(10);
      ASSERT_FALSE(j.is_null()) << "the watch stream stopped";
      if (j.value("class", "") == "event") events.push_back(j);
      if (j.value("class", "") == "pose" && j["frame"].get<int>() >= frame) return;
    }
    FAIL() << "frame " << frame << " never came";
  }
  json snapshot(const std::string& scan) {
    return client->request(R"({"cmd":"snapshot","scan":")" + scan + R"("})", 10);
  }
};

TEST(Vodomd, AfterABlackoutThePoseIsRelocalizedAndWatchersAreTold) {
  Replay replay("blackout");
  ASSERT_NO_FATAL_FAILURE(replay.connect());
  const synth::SyntheticSource& source = replay.source;
  std::vector<json>& events = replay.events;
  auto reach = [&](int frame) { replay.reach(frame); };
  auto snapshot = [&](const std::string& scan) { return replay.snapshot(scan); };
  // Station B stands from frame 120 to 240, covered from 160 to 200.
  reach(125);
  const json before = snapshot("B before");
  ASSERT_TRUE(before["ok"].get<bool>()) << before.dump();
  EXPECT_EQ(before["segment"], 0);
  reach(170);
  const json blind = snapshot("blind");
  EXPECT_EQ(blind["error"]["code"], "not_tracking") << blind.dump();
  reach(206);
  const json after = snapshot("B after");
  ASSERT_TRUE(after["ok"].get<bool>()) << after.dump();
  EXPECT_EQ(after["segment"], 0);
  const Pose T_before = pose_of(before["T_scanner"]), T_after = pose_of(after["T_scanner"]);
  EXPECT_LT(1e3 * (T_after.translation() - T_before.translation()).norm(), 1.0);
  EXPECT_LT(rotation_angle_deg(T_before.linear().transpose() * T_after.linear()), 0.02);
  // Station C from frame 340, after 1.2 m walked blind (covered 280 to 300).
  reach(350);
  const json at_c = snapshot("C");
  ASSERT_TRUE(at_c["ok"].get<bool>()) << at_c.dump();
  EXPECT_EQ(at_c["segment"], 0);
  const Pose truth = source.T_world_rect(0).inverse() * source.T_world_rect(at_c["frame"].get<double>());
  const double c_mm = 1e3 * (pose_of(at_c["T"]).translation() - truth.translation()).norm();
  // Measured 8.7 mm at 320x256, in the normal and the sanitized build alike
  // (the walk's own drift; bound: half again); held, it would be 1.2 m.
  EXPECT_LT(c_mm, 13.0) << at_c.dump();
  reach(360);
  std::string told;
  for (const json& e : events) told += e.dump() + "\n";
  ASSERT_EQ(events.size(), 2u) << told;
  EXPECT_NEAR(events[0]["frame"].get<double>(), 200, 3);
  EXPECT_LT(events[0]["jump_mm"].get<double>(), 2.0);
  EXPECT_NEAR(events[1]["frame"].get<double>(), 300, 3);
  EXPECT_GT(events[1]["jump_mm"].get<double>(), 1000.0);
  EXPECT_EQ(events[1]["segment"], 0);
  std::printf("[ figures  ] blackout replayed: station B %.3f mm apart before and after its cover; station C %.1f mm "
              "from the truth; jumps %.2f mm and %.0f mm\n",
              1e3 * (T_after.translation() - T_before.translation()).norm(), c_mm, events[0]["jump_mm"].get<double>(),
              events[1]["jump_mm"].get<double>());
}

// `revisit` replayed at 320x256: back at the first station the odometer
// closes the loop, watchers are told, the snapshot taken there is where the
// rig is, and the snapshots of the stations before follow their keyframes:
// revised in the journal, with the pose as taken beside, and read back so
// after a restart.
TEST(Vodomd, BackAtTheFirstStationTheLoopIsClosedAndTheSnapshotsFollow) {
  Replay replay("revisit");
  ASSERT_NO_FATAL_FAILURE(replay.connect());
  const synth::SyntheticSource& source = replay.source;
  auto error_mm = [&](const json& snapshot) {
    const Pose truth = source.T_world_rect(0).inverse() * source.T_world_rect(snapshot["frame"].get<double>());
    return 1e3 * (pose_of(snapshot["T"]).translation() - truth.translation()).norm();
  };
  // Stations A (frames 0-30), B (90-120), C (180-210), each snapshotted at rest.
  std::vector<json> taken;
  for (const auto& [frame, scan] : std::vector<std::pair<int, std::string>>{{8, "A"}, {95, "B"}, {185, "C"}}) {
    ASSERT_NO_FATAL_FAILURE(replay.reach(frame));
    taken.push_back(replay.snapshot(scan));
    ASSERT_TRUE(taken.back()["ok"].get<bool>()) << taken.back().dump();
    ASSERT_TRUE(taken.back().contains("keyframe")) << taken.back().dump();
    EXPECT_EQ(taken.back()["revision"], 0);
  }
  // The first station again, from a step beside it: frames 415 to 459.
  ASSERT_NO_FATAL_FAILURE(replay.reach(430));
  const json again = replay.snapshot("A again");
  ASSERT_TRUE(again["ok"].get<bool>()) << again.dump();
  EXPECT_EQ(again["segment"], 0);
  EXPECT_TRUE(again["joined"].get<bool>());
  const double mm = error_mm(again);
  auto of_kind = [&](const std::string& kind) {
    std::vector<json> out;
    for (const json& e : replay.events)
      if (e["event"] == kind) out.push_back(e);
    return out;
  };
  const std::vector<json> closed = of_kind("loop_closed");
  ASSERT_EQ(closed.size(), 1u) << replay.events.size() << " events";
  EXPECT_GE(closed[0]["frame"].get<int>(), 350);
  EXPECT_EQ(closed[0]["segment"], 0);
  EXPECT_TRUE(of_kind("relocalized").empty());
  // Measured 3.4 mm here (closed at frame 410) and 10.2 mm by vodom run at
  // this size (closed at frame 389; a replay in real time can skip frames);
  // bound: the larger plus half.
  EXPECT_LT(mm, 15.3) << again.dump();

  // B and C were measured from keyframes the closure moved: revised within
  // a second of it. A's keyframe is the one the loop closed on, which holds.
  auto stored = [&] { return replay.client->request(R"({"cmd":"snapshots"})")["snapshots"]; };
  ASSERT_TRUE(test::wait_until([&] { return stored()[2]["revision"].get<int>() >= 1; }, 5.0)) << stored().dump();
  ASSERT_NO_FATAL_FAILURE(replay.reach(459));
  ASSERT_NO_FATAL_FAILURE(replay.reach(459));
  const json list = stored();
  ASSERT_EQ(list.size(), 4u);
  EXPECT_EQ(list[0]["revision"], 0);
  const std::vector<json> revised = of_kind("revised");
  for (int k = 1; k <= 2; ++k) {
    const json& s = list[k];
    ASSERT_GE(s["revision"].get<int>(), 1) << s.dump();
    EXPECT_EQ(s["revised"]["reason"], "loop_closed");
    EXPECT_EQ(s["revised"]["frame"], closed[0]["frame"]);
    EXPECT_EQ(s["segment"], 0);
    // The pose as taken is kept beside the revised one, which moved.
    EXPECT_EQ(pose_of(s["original"]["T"]).matrix(), pose_of(taken[k]["T"]).matrix());
    EXPECT_EQ(pose_of(s["original"]["T_scanner"]).matrix(), pose_of(taken[k]["T_scanner"]).matrix());
    const Pose moved = pose_of(s["original"]["T_scanner"]).inverse(Eigen::Isometry) * pose_of(s["T_scanner"]);
    EXPECT_GT(1e3 * moved.translation().norm(), 0.05);
    // Its uncertainty as the closed loop now holds its keyframe's: less
    // than as taken, the covariance as taken beside it.
    ASSERT_TRUE(s.contains("covariance") && s["original"].contains("covariance")) << s.dump();
    EXPECT_EQ(s["original"]["covariance"], taken[k]["covariance"]);
    auto position_mm = [](const json& c) {
      return 1e3 * std::sqrt(c[0][0].get<double>() + c[1][1].get<double>() + c[2][2].get<double>());
    };
    const double sigma_taken = position_mm(taken[k]["covariance"]), sigma_revised = position_mm(s["covariance"]);
    std::printf("[ figures  ] revisit replayed: station %s position sigma %.2f mm as taken, %.2f mm as revised\n",
                taken[k]["scan"].get<std::string>().c_str(), sigma_taken, sigma_revised);
    EXPECT_LT(sigma_revised, sigma_taken);
    // Watchers were told, with the same move.
    const auto told = std::find_if(revised.begin(), revised.end(), [&](const json& e) {
      return e["seq"] == s["seq"] && e["revision"] == s["revision"];
    });
    ASSERT_NE(told, revised.end()) << s.dump();
    EXPECT_NEAR((*told)["moved_mm"].get<double>(), 1e3 * moved.translation().norm(), 1e-6);
    std::printf("[ figures  ] revisit replayed: station %s %.2f mm from the truth as taken, %.2f mm as revised "
                "(moved %.2f mm, %.4f deg)\n",
                taken[k]["scan"].get<std::string>().c_str(), error_mm(taken[k]), error_mm(s),
                (*told)["moved_mm"].get<double>(), (*told)["moved_deg"].get<double>());
    // Measured 9.7 mm (B) and 8.2 mm (C) as revised (10.3 and 8.6 as
    // taken): at this size the walk's own drift, which a closure spreads
    // but does not remove; bound: the larger plus half.
    EXPECT_LT(error_mm(s), 14.5) << s.dump();
  }
  // health says what the map holds: every keyframe of the walk, within the
  // default profile's capacity. Measured 47 keyframes, 5.5 MB (the newest
  // 16 with their images); bounds: half and twice that (a replay in real
  // time can skip frames, and with them keyframes).
  const json map = replay.client->request("health")["map"];
  EXPECT_EQ(map["capacity"], 5000) << map.dump();
  EXPECT_GE(map["keyframes"].get<int>(), 24) << map.dump();
  EXPECT_LE(map["keyframes"].get<int>(), 94) << map.dump();
  EXPECT_GT(map["mb"].get<double>(), 2.7) << map.dump();
  EXPECT_LT(map["mb"].get<double>(), 11.0) << map.dump();
  std::printf("[ figures  ] revisit replayed: the map holds %d keyframes, %.1f MB\n", map["keyframes"].get<int>(),
              map["mb"].get<double>());
  // A rendered rig's rows agree (KeyframeOdometer.TheRowsOfAKnockedRigAreMeasured):
  // `vodom run` on these frames measured at most 0.053 px at the corners on
  // any frame, 0.006 px on the last; bound the largest plus half.
  const json stereo = replay.client->request("health")["stereo"];
  ASSERT_TRUE(stereo["rows"].is_object()) << stereo.dump();
  EXPECT_LT(stereo["rows"]["worst_px"].get<double>(), 0.08) << stereo.dump();
  EXPECT_TRUE(stereo["problem"].is_null()) << stereo.dump();
  std::printf("[ figures  ] revisit replayed: the rows differ by %.3f px at the centre, up to %.3f px at the corners\n",
              stereo["rows"]["offset_px"].get<double>(), stereo["rows"]["worst_px"].get<double>());
  std::printf("[ figures  ] revisit replayed: loop closed at frame %d, the pose moved %.1f mm; the first station again "
              "%.1f mm from the truth\n",
              closed[0]["frame"].get<int>(), closed[0]["jump_mm"].get<double>(), mm);

  // Read back from the journal by the next start, revisions and all.
  EXPECT_EQ(replay.daemon->stop(), 0);
  replay.client.reset();
  replay.watcher.reset();
  test::Daemon next((replay.dir.path() / "state").string(),
                    {"--source", (replay.dir.path() / "revisit").string(), "--realtime"});
  ASSERT_TRUE(next.ready()) << next.log_text();
  test::LineClient again_client(next.unix_socket());
  again_client.read_json();
  const json read_back = again_client.request(R"({"cmd":"snapshots"})")["snapshots"];
  ASSERT_EQ(read_back.size(), list.size());
  for (std::size_t k = 0; k < list.size(); ++k) {
    EXPECT_EQ(read_back[k]["revision"], list[k]["revision"]);
    EXPECT_EQ(pose_of(read_back[k]["T_scanner"]).matrix(), pose_of(list[k]["T_scanner"]).matrix());
    if (list[k].contains("original")) {
      EXPECT_EQ(pose_of(read_back[k]["original"]["T"]).matrix(), pose_of(list[k]["original"]["T"]).matrix());
    }
  }
}

}  // namespace
}  // namespace vodom
