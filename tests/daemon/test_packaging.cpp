// The systemd unit passes systemd-analyze verify (when systemd-analyze is
// there), and the shipped config is accepted by vodomd.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <sstream>

#include "daemon/config.h"
#include "tests/support/test_support.h"

namespace vodom {
namespace {

TEST(Packaging, UnitPassesSystemdAnalyzeVerify) {
  if (test::run_command("command -v systemd-analyze >/dev/null 2>&1") != 0) {
    GTEST_SKIP() << "systemd-analyze is not installed";
  }
  test::TempDir dir;
  std::ifstream in(std::string(VODOM_SOURCE_DIR) + "/systemd/vodomd.service");
  std::stringstream unit;
  unit << in.rdbuf();
  std::string text = unit.str();
  // Point ExecStart at the built binary: verify checks that it exists.
  const std::string from = "/usr/sbin/vodomd", to = test::binary("vodomd").string();
  text.replace(text.find(from), from.size(), to);
  std::ofstream(dir.path() / "vodomd.service") << text;
  std::string out;
  EXPECT_EQ(test::run_command("systemd-analyze verify " + (dir.path() / "vodomd.service").string() + " 2>&1", &out), 0)
      << out;
  EXPECT_EQ(out, "") << out;
  EXPECT_NE(text.find("Type=notify"), std::string::npos);
  EXPECT_NE(text.find("WatchdogSec="), std::string::npos);
}

TEST(Packaging, ShippedConfigIsValid) {
  const Config c = load_config(std::string(VODOM_SOURCE_DIR) + "/systemd/vodomd.conf");
  EXPECT_EQ(c.source, "v4l2");
  EXPECT_EQ(c.listen, std::vector<std::string>{"127.0.0.1:7460"});
}

}  // namespace
}  // namespace vodom
