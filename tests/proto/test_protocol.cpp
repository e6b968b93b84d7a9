// The request parser and reply builders, without sockets.
#include <gtest/gtest.h>

#include "proto/base64.h"
#include "proto/protocol.h"

namespace vodom::proto {
namespace {

Request ok(const std::string& line) {
  const ParseResult r = parse_request(line);
  EXPECT_TRUE(std::holds_alternative<Request>(r)) << line;
  return std::holds_alternative<Request>(r) ? std::get<Request>(r) : Request{};
}

Error bad(const std::string& line) {
  const ParseResult r = parse_request(line);
  EXPECT_TRUE(std::holds_alternative<Error>(r)) << line;
  return std::holds_alternative<Error>(r) ? std::get<Error>(r) : Error{};
}

TEST(Protocol, JsonAndBareWordsAreTheSameRequest) {
  EXPECT_EQ(ok(R"({"cmd":"pose"})").command, Command::pose);
  EXPECT_EQ(ok("pose").command, Command::pose);
  EXPECT_EQ(ok("  health \r").command, Command::health);
  EXPECT_TRUE(ok("watch on").enable);
  EXPECT_FALSE(ok("watch off").enable);
  EXPECT_EQ(ok("snapshot nave west").label.value(), "nave west");
  EXPECT_EQ(ok(R"({"cmd":"snapshot","scan":"nave west"})").label.value(), "nave west");
  EXPECT_EQ(ok("snapshots text").format, "text");
}

TEST(Protocol, PoseAtATimeSnapshotWaitAndSiteOrigin) {
  const Request at = ok(R"({"cmd":"pose","t_wall":1765800000.123456789})");
  EXPECT_EQ(at.time_base.value(), "t_wall");
  EXPECT_NEAR(static_cast<double>(at.t_ns), 1765800000.123456789e9, 300.0);  // a double's precision there
  EXPECT_EQ(ok(R"({"cmd":"pose","t_source":3.75})").t_ns, 3'750'000'000);
  EXPECT_FALSE(ok("pose").time_base);
  EXPECT_EQ(bad(R"({"cmd":"pose","t_source":1,"t_monotonic":2})").code, "bad_argument");
  EXPECT_EQ(bad(R"({"cmd":"pose","t_source":null})").code, "bad_argument");
  EXPECT_EQ(bad(R"({"cmd":"pose","t_source":1e300})").code, "bad_argument");
  EXPECT_EQ(bad(R"({"cmd":"health","t_source":1})").code, "bad_argument");

  EXPECT_TRUE(ok("snapshot hall").wait);
  EXPECT_FALSE(ok(R"({"cmd":"snapshot","wait":false})").wait);
  EXPECT_EQ(bad(R"({"cmd":"snapshot","wait":"no"})").code, "bad_argument");

  const Request origin = ok(R"({"cmd":"set_origin","T_site_scanner":[[1,0,0,10],[0,1,0,20],[0,0,1,3.5],[0,0,0,1]]})");
  ASSERT_TRUE(origin.T_site_scanner);
  EXPECT_EQ((*origin.T_site_scanner)[3], 10.0);
  EXPECT_EQ((*origin.T_site_scanner)[11], 3.5);
  EXPECT_TRUE(is_control(Command::set_origin));
  EXPECT_EQ(bad("set_origin").code, "bad_argument");
  EXPECT_EQ(bad(R"({"cmd":"set_origin"})").code, "bad_argument");
  EXPECT_EQ(bad(R"({"cmd":"set_origin","T_site_scanner":[[1,0,0],[0,1,0],[0,0,1]]})").code, "bad_argument");
  EXPECT_EQ(bad(R"({"cmd":"set_origin","T_site_scanner":[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,"x"]]})").code,
            "bad_argument");
}

TEST(Protocol, IdIsEchoedEvenOnErrors) {
  EXPECT_EQ(ok(R"({"cmd":"pose","id":17})").id, 17);
  EXPECT_EQ(ok(R"({"cmd":"pose","id":"abc"})").id, "abc");
  EXPECT_EQ(bad(R"({"cmd":"jump","id":4})").id, 4);
  const auto reply = error_reply(bad(R"({"cmd":"jump","id":4})"));
  EXPECT_EQ(reply["id"], 4);
  EXPECT_FALSE(reply["ok"].get<bool>());
  EXPECT_EQ(reply["class"], "error");
}

TEST(Protocol, ErrorsHaveStableCodes) {
  EXPECT_EQ(bad("{").code, "invalid_json");
  EXPECT_EQ(bad("[1]").code, "not_an_object");
  EXPECT_EQ(bad("42").code, "not_an_object");
  EXPECT_EQ(bad("fly").code, "unknown_command");
  EXPECT_EQ(bad(R"({"id":1})").code, "bad_argument");
  EXPECT_EQ(bad(R"({"cmd":7})").code, "bad_argument");
  EXPECT_EQ(bad(R"({"cmd":"watch","rate":"fast"})").code, "bad_argument");
  EXPECT_EQ(bad(R"({"cmd":"watch","rate":0})").code, "bad_argument");
  EXPECT_EQ(bad(R"({"cmd":"watch","enable":"yes"})").code, "bad_argument");
  EXPECT_EQ(bad(R"({"cmd":"snapshots","since":1.5})").code, "bad_argument");
  EXPECT_EQ(bad(R"({"cmd":"pose","colour":"red"})").code, "bad_argument");
  EXPECT_EQ(bad("").code, "empty_request");
  EXPECT_EQ(bad("\xff\xfe").code, "invalid_json");
  EXPECT_EQ(bad("watch sideways").code, "bad_argument");
  EXPECT_EQ(bad("pose now").code, "bad_argument");
}

TEST(Protocol, RepliesAreOneLineWithClassFirst) {
  const std::string line = to_line(ok_reply("pose", 3, {{"frame", 9}}));
  EXPECT_EQ(line.back(), '\n');
  EXPECT_EQ(line.find('\n'), line.size() - 1);
  EXPECT_EQ(line.rfind("{\"class\":\"pose\"", 0), 0u) << line;
  const auto b = banner("1.2.3");
  EXPECT_EQ(b["protocol"]["major"], kProtocolMajor);
  EXPECT_TRUE(is_control(Command::snapshot));
  EXPECT_TRUE(is_control(Command::reset));
  EXPECT_FALSE(is_control(Command::pose));
}

TEST(Base64, RoundTripsEveryLengthAndRejectsForeignCharacters) {
  EXPECT_EQ(base64_encode({'M', 'a', 'n'}), "TWFu");
  EXPECT_EQ(base64_encode({'M', 'a'}), "TWE=");
  EXPECT_EQ(base64_encode({'M'}), "TQ==");
  for (std::size_t n = 0; n < 40; ++n) {
    std::vector<unsigned char> data(n);
    for (std::size_t i = 0; i < n; ++i) data[i] = static_cast<unsigned char>(i * 37 + 11);
    EXPECT_EQ(base64_decode(base64_encode(data)).value(), data) << n;
  }
  EXPECT_FALSE(base64_decode("TW*u").has_value());
}

}  // namespace
}  // namespace vodom::proto
