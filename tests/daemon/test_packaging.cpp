// The systemd unit passes systemd-analyze verify (when systemd-analyze is
// there), the shipped config is the one vodomd prints, and config values
// parse as documented; notifications to the manager never wait.
#include <gtest/gtest.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <unistd.h>

#include <chrono>
#include <cstdlib>
#include <cstring>

#include <filesystem>
#include <fstream>
#include <sstream>

#include "daemon/config.h"
#include "daemon/notify.h"
#include "tests/support/test_support.h"

namespace vodom {
namespace {

// The shipped unit with ExecStart pointed at the built binary (systemd-analyze
// checks that it exists), written to `dir`/vodomd.service; returns its text.
std::string unit_for_built_binary(const test::TempDir& dir) {
  std::ifstream in(std::string(VODOM_SOURCE_DIR) + "/systemd/vodomd.service");
  std::stringstream unit;
  unit << in.rdbuf();
  std::string text = unit.str();
  const std::string from = "/usr/sbin/vodomd", to = test::binary("vodomd").string();
  text.replace(text.find(from), from.size(), to);
  std::ofstream(dir.path() / "vodomd.service") << text;
  return text;
}

TEST(Packaging, UnitPassesSystemdAnalyzeVerify) {
  if (test::run_command("command -v systemd-analyze >/dev/null 2>&1") != 0) {
    GTEST_SKIP() << "systemd-analyze is not installed";
  }
  test::TempDir dir;
  const std::string text = unit_for_built_binary(dir);
  std::string out;
  EXPECT_EQ(test::run_command("systemd-analyze verify " + (dir.path() / "vodomd.service").string() + " 2>&1", &out), 0)
      << out;
  EXPECT_EQ(out, "") << out;
  EXPECT_NE(text.find("Type=notify"), std::string::npos);
  EXPECT_NE(text.find("WatchdogSec="), std::string::npos);
}

// systemd's own measure of what the unit leaves open: 1.7 with what the
// service needs (cameras, the network, its state directory), printed to one
// decimal; a margin of 0.05, so that losing almost any one hardening option
// fails here (ProtectSystem, PrivateTmp, ProtectHome, NoNewPrivileges,
// PrivateMounts, ProtectProc, the system call filters, the namespaces, the
// capabilities; the lightest, RemoveIPC and MemoryDenyWriteExecute, stay
// under the rounding).
TEST(Packaging, SecurityExposureStaysLow) {
  if (test::run_command("systemd-analyze security --help 2>/dev/null | grep -q -- --offline") != 0) {
    GTEST_SKIP() << "systemd-analyze with `security --offline` is not installed";
  }
  test::TempDir dir;
  unit_for_built_binary(dir);
  std::string out;
  ASSERT_EQ(test::run_command("systemd-analyze security --offline=true --no-pager " +
                                  (dir.path() / "vodomd.service").string() + " 2>&1",
                              &out),
            0)
      << out;
  const std::string marker = "Overall exposure level for vodomd.service: ";
  const std::size_t at = out.find(marker);
  ASSERT_NE(at, std::string::npos) << out;
  const double exposure = std::stod(out.substr(at + marker.size()));
  std::printf("systemd-analyze security exposure: %.1f\n", exposure);
  EXPECT_LE(exposure, 1.75) << out;
}

TEST(Packaging, ShippedConfigIsWhatVodomdPrints) {
  // One table defines the keys: the shipped file, `--print-config` and the
  // parser cannot drift apart.
  std::ifstream in(std::string(VODOM_SOURCE_DIR) + "/systemd/vodomd.conf");
  std::stringstream shipped;
  shipped << in.rdbuf();
  std::string printed;
  ASSERT_EQ(test::run_command(test::binary("vodomd").string() + " --print-config", &printed), 0);
  EXPECT_EQ(shipped.str(), printed) << "regenerate with: vodomd --print-config > systemd/vodomd.conf";
  EXPECT_EQ(printed, config_reference());
  // Every key is in it, with its default, and the file parses to the defaults.
  const Config defaults;
  for (const ConfigKey& key : config_keys()) {
    EXPECT_NE(printed.find("# " + std::string(key.name) + " = " + key.get(defaults)), std::string::npos)
        << key.name;
  }
  const Config c = load_config(std::string(VODOM_SOURCE_DIR) + "/systemd/vodomd.conf");
  EXPECT_EQ(c.source, "v4l2");
  EXPECT_EQ(c.listen, std::vector<std::string>{"127.0.0.1:7460"});
  // Uncommented, each line sets its key to the value it shows.
  test::TempDir dir;
  std::string uncommented;
  std::istringstream lines(printed);
  for (std::string line; std::getline(lines, line);) {
    for (const ConfigKey& key : config_keys()) {
      const std::string prefix = "# " + std::string(key.name) + " = ";
      if (line.rfind(prefix, 0) != 0) continue;
      const std::string value = key.get(defaults);
      if (!value.empty()) uncommented += std::string(key.name) + " = " + value + "\n";
    }
  }
  std::ofstream(dir.path() / "all.conf") << uncommented;
  const Config all = load_config((dir.path() / "all.conf").string());
  for (const ConfigKey& key : config_keys()) EXPECT_EQ(key.get(all), key.get(defaults)) << key.name;
}

TEST(Config, AllowListsParseWithAsioAndMatchAddresses) {
  namespace ip = boost::asio::ip;
  const Network lan = parse_network("192.168.10.0/24");
  EXPECT_TRUE(network_contains(lan, ip::make_address("192.168.10.20")));
  EXPECT_FALSE(network_contains(lan, ip::make_address("192.168.11.20")));
  EXPECT_TRUE(network_contains(lan, ip::make_address("::ffff:192.168.10.7")));  // v4-mapped
  const Network host = parse_network("10.1.2.3");
  EXPECT_TRUE(network_contains(host, ip::make_address("10.1.2.3")));
  EXPECT_FALSE(network_contains(host, ip::make_address("10.1.2.4")));
  const Network loopback6 = parse_network("::1/128");
  EXPECT_TRUE(network_contains(loopback6, ip::make_address("::1")));
  EXPECT_FALSE(network_contains(loopback6, ip::make_address("127.0.0.1")));
  EXPECT_TRUE(network_contains(parse_network("0.0.0.0/0"), ip::make_address("8.8.8.8")));
  for (const char* bad : {"10.0.0.0/33", "300.1.1.1", "::1/129", "host.example", "10.0.0.0/", ""}) {
    EXPECT_THROW(parse_network(bad), ConfigError) << bad;
  }
  Config c;
  EXPECT_THROW(set_config_value(c, "allow", "127.0.0.0/8, nonsense"), ConfigError);
  set_config_value(c, "allow", "10.0.0.0/8 , ::1");
  EXPECT_EQ(c.allow, (std::vector<std::string>{"10.0.0.0/8", "::1"}));
}

// A manager that does not read: its queue fills (net.unix.max_dgram_qlen),
// and a notification is dropped at once instead of blocking the caller.
TEST(Notify, AFullManagerQueueDropsInsteadOfWaiting) {
  test::TempDir dir;
  const std::string path = dir.str() + "/notify.sock";
  const int fd = ::socket(AF_UNIX, SOCK_DGRAM | SOCK_CLOEXEC, 0);
  ASSERT_GE(fd, 0);
  sockaddr_un a{};
  a.sun_family = AF_UNIX;
  std::strncpy(a.sun_path, path.c_str(), sizeof a.sun_path - 1);
  ASSERT_EQ(::bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof a), 0);
  const char* before = std::getenv("NOTIFY_SOCKET");
  const std::string saved = before ? before : "";
  ::setenv("NOTIFY_SOCKET", path.c_str(), 1);
  int sent = 0, dropped = 0;
  const auto start = std::chrono::steady_clock::now();
  for (int i = 0; i < 2000; ++i) {
    const NotifyResult r = notify_manager("STATUS=message " + std::to_string(i));
    sent += r == NotifyResult::sent;
    dropped += r == NotifyResult::dropped;
  }
  const double took_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  EXPECT_GT(sent, 0);
  EXPECT_GT(dropped, 0) << "2000 datagrams fit the queue: raise the count";
  EXPECT_EQ(sent + dropped, 2000);
  EXPECT_LT(took_s, 10.0);  // it never waits; a blocking send would hang here
  char buffer[64] = {};
  ASSERT_GT(::recv(fd, buffer, sizeof buffer - 1, MSG_DONTWAIT), 0);
  EXPECT_STREQ(buffer, "STATUS=message 0");
  // Read again, it is sent again.
  while (::recv(fd, buffer, sizeof buffer, MSG_DONTWAIT) > 0) {
  }
  EXPECT_EQ(notify_manager("WATCHDOG=1"), NotifyResult::sent);
  ::unsetenv("NOTIFY_SOCKET");
  EXPECT_EQ(notify_manager("READY=1"), NotifyResult::no_manager);
  if (before) ::setenv("NOTIFY_SOCKET", saved.c_str(), 1);
  ::close(fd);
}

}  // namespace
}  // namespace vodom
