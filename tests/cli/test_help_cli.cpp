// `vodom --help` lists every subcommand of the command-line contract
// (docs/cli.md), and each answers its own --help.
#include <gtest/gtest.h>

#include <string>

#include "tests/support/test_support.h"

namespace vodom {
namespace {

TEST(HelpCli, ListsEverySubcommandAndEachHasItsHelp) {
  std::string out;
  ASSERT_EQ(test::run_command(test::binary("vodom").string() + " --help", &out), 0);
  for (const char* name : {"synth", "run", "eval", "bench", "cameras", "record", "calibrate", "align", "precision",
                           "register", "pose", "watch", "snapshot", "snapshots", "reset", "health", "view", "load"}) {
    EXPECT_NE(out.find(std::string("  vodom ") + name + " "), std::string::npos) << name << " missing:\n" << out;
    std::string own;
    EXPECT_EQ(test::run_command(test::binary("vodom").string() + " " + name + " --help 2>&1", &own), 0)
        << name << ": " << own;
    EXPECT_NE(own.find("--help"), std::string::npos) << name << ": " << own;
  }
  EXPECT_EQ(test::run_command(test::binary("vodom").string() + " fly 2>&1", &out), 2);
  EXPECT_NE(out.find("unknown command 'fly'"), std::string::npos) << out;
}

}  // namespace
}  // namespace vodom
