// The status page in a real headless browser (Debian's chromium) against a
// vodomd replaying a rendered walk, and its HTTP side on a real socket.
#include <gtest/gtest.h>

#include <poll.h>
#include <sys/socket.h>
#include <sys/wait.h>

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "tests/daemon/daemon_harness.h"
#include "tests/support/test_support.h"

namespace vodom {
namespace {
namespace fs = std::filesystem;
using nlohmann::json;

// Runs a command; its standard output, or nullopt when it fails.
std::optional<std::string> run(const std::string& command) {
  FILE* pipe = ::popen(command.c_str(), "r");
  if (!pipe) return std::nullopt;
  std::string out;
  char buffer[4096];
  while (std::size_t n = std::fread(buffer, 1, sizeof buffer, pipe)) out.append(buffer, n);
  const int status = ::pclose(pipe);
  if (!WIFEXITED(status) || WEXITSTATUS(status) != 0) return std::nullopt;
  return out;
}

// One HTTP/1.1 exchange on a fresh connection: status line and body.
std::pair<std::string, std::string> http(int port, const std::string& method, const std::string& path,
                                         const std::string& body = "") {
  test::LineClient c(port);
  std::ostringstream request;
  request << method << " " << path << " HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n";
  if (!body.empty()) request << "Content-Type: application/json\r\nContent-Length: " << body.size() << "\r\n";
  request << "\r\n" << body;
  EXPECT_TRUE(c.send_raw(request.str()));
  std::string reply;
  for (;;) {
    pollfd p{c.fd(), POLLIN, 0};
    if (::poll(&p, 1, 10000) <= 0) break;
    char buffer[65536];
    const ssize_t n = ::recv(c.fd(), buffer, sizeof buffer, 0);
    if (n <= 0) break;
    reply.append(buffer, static_cast<std::size_t>(n));
  }
  const auto line_end = reply.find("\r\n");
  const auto head_end = reply.find("\r\n\r\n");
  if (line_end == std::string::npos || head_end == std::string::npos) return {reply, ""};
  return {reply.substr(0, line_end), reply.substr(head_end + 4)};
}

// The number in name="N", or -1. (No std::regex: GCC 12's warns inside
// itself under the sanitizers' -O1.)
int attribute(const std::string& dom, const std::string& name) {
  const std::string key = name + "=\"";
  const auto at = dom.find(key);
  if (at == std::string::npos) return -1;
  const auto begin = at + key.size(), end = dom.find('"', begin);
  const std::string digits = dom.substr(begin, end == std::string::npos ? 0 : end - begin);
  if (digits.empty() || digits.find_first_not_of("0123456789") != std::string::npos) return -1;
  return std::stoi(digits);
}

TEST(StatusPage, ShowsTheStateTheImageAndTheTrackInARealBrowser) {
  const fs::path chromium = "/usr/bin/chromium";
  if (!fs::exists(chromium)) GTEST_SKIP() << "chromium is not installed (scripts/test installs it)";
#if defined(__SANITIZE_ADDRESS__)
  // The browser's load starves the sanitized daemons of the tests run beside
  // it; the page's HTTP side is still tested here (the tests below), the
  // browser in the main suite.
  GTEST_SKIP() << "the browser run belongs to the main suite, not the sanitizer build";
#endif
  test::TempDir dir;
  const int port = test::free_port();
  test::Daemon daemon((dir.path() / "state").string(),
                      {"--source", "synthetic:stations", "--loop", "--realtime", "--set", "synthetic_size=320x256",
                       "--set", "http=127.0.0.1:" + std::to_string(port)});
  ASSERT_TRUE(daemon.ready()) << daemon.log_text();
  test::LineClient c(daemon.unix_socket());
  c.read_json();
  test::wait_for_pose(c, [](const json& p) { return p["state"] == "tracking" && p["frame"].get<int>() > 40; }, 30);
  ASSERT_TRUE(c.request(R"({"cmd":"snapshot","wait":false,"scan":"nave-west"})")["ok"].get<bool>());

  const std::string url = "http://127.0.0.1:" + std::to_string(port) + "/";
  // Each run with a profile of its own, and bounded in time.
  auto browser = [&](const std::string& profile) {
    return "timeout 120 " + chromium.string() +
           " --headless --no-sandbox --disable-gpu --disable-dev-shm-usage --hide-scrollbars --no-first-run"
           " --user-data-dir=" + (dir.path() / profile).string() +
           " --window-size=1000,1300 --virtual-time-budget=8000";
  };
  const auto dom = run(browser("dom") + " --dump-dom " + url + " 2>/dev/null");
  ASSERT_TRUE(dom) << "chromium failed on " << url;
  EXPECT_NE(dom->find("data-state=\"tracking\""), std::string::npos) << *dom;
  EXPECT_NE(dom->find("data-image=\"loaded\""), std::string::npos) << "no image shown";
  EXPECT_GT(attribute(*dom, "data-points"), 10) << "no trajectory drawn";
  EXPECT_NE(dom->find("nave-west"), std::string::npos) << "the snapshot is not listed";
  const auto button = dom->find("<button id=\"snapshot\"");
  ASSERT_NE(button, std::string::npos);
  const std::string tag = dom->substr(button, dom->find('>', button) - button + 1);
  EXPECT_EQ(tag.find("disabled"), std::string::npos) << "the button is disabled for a loopback client: " << tag;

  // The screenshot, for the test log.
  const fs::path shot = fs::path(VODOM_TEST_OUTPUT_DIR) / "status_page.png";
  fs::create_directories(shot.parent_path());
  ASSERT_TRUE(run(browser("shot") + " --screenshot=" + shot.string() + " " + url + " >/dev/null 2>&1"));
  EXPECT_GT(fs::file_size(shot), 20000u);
  std::printf("[ figures ] status page screenshot: %s\n", shot.c_str());
  RecordProperty("screenshot", shot.string());
}

TEST(StatusPage, ServesItsFilesAndGuardsTheSnapshotButton) {
  test::TempDir dir;
  const int port = test::free_port();
  // Loopback outside `allow`: the page is served, its button refused.
  test::Daemon daemon((dir.path() / "state").string(),
                      {"--source", "synthetic:static", "--set", "synthetic_size=160x128", "--set",
                       "http=127.0.0.1:" + std::to_string(port), "--set", "allow=10.1.2.0/24"});
  ASSERT_TRUE(daemon.ready()) << daemon.log_text();
  test::LineClient c(daemon.unix_socket());
  c.read_json();
  test::wait_for_pose(c, [](const json& p) { return p["state"] == "tracking"; }, 30);

  const auto [index_status, index] = http(port, "GET", "/");
  EXPECT_EQ(index_status, "HTTP/1.1 200 OK");
  EXPECT_NE(index.find("vodom.js"), std::string::npos);
  EXPECT_EQ(http(port, "GET", "/vodom.js").first, "HTTP/1.1 200 OK");
  EXPECT_EQ(http(port, "GET", "/view.jpg").first, "HTTP/1.1 200 OK");
  EXPECT_EQ(http(port, "GET", "/../etc/passwd").first, "HTTP/1.1 404 Not Found");
  const auto [status_line, status_body] = http(port, "GET", "/status.json");
  ASSERT_EQ(status_line, "HTTP/1.1 200 OK");
  const json status = json::parse(status_body);
  EXPECT_EQ(status["pose"]["state"], "tracking");
  EXPECT_FALSE(status["control"].get<bool>());
  const auto [refused_line, refused] = http(port, "POST", "/snapshot", R"({"scan":"from the page"})");
  EXPECT_EQ(refused_line, "HTTP/1.1 403 Forbidden");
  EXPECT_EQ(json::parse(refused)["error"]["code"], "forbidden");
  EXPECT_EQ(http(port, "DELETE", "/snapshot").first, "HTTP/1.1 405 Method Not Allowed");
  // Garbage on the port does not disturb the daemon.
  {
    test::LineClient garbage(port);
    garbage.send_raw(std::string(20000, 'x') + "\r\n\r\n");
    EXPECT_TRUE(garbage.closed_by_peer(10));
  }
  EXPECT_TRUE(c.request(R"({"cmd":"snapshots"})")["snapshots"].empty());
  EXPECT_EQ(c.request("pose")["state"], "tracking");
}

TEST(StatusPage, TakesASnapshotForAnAllowedClient) {
  test::TempDir dir;
  const int port = test::free_port();
  test::Daemon daemon((dir.path() / "state").string(),
                      {"--source", "synthetic:static", "--set", "synthetic_size=160x128", "--set",
                       "http=127.0.0.1:" + std::to_string(port)});
  ASSERT_TRUE(daemon.ready()) << daemon.log_text();
  test::LineClient c(daemon.unix_socket());
  c.read_json();
  test::wait_for_pose(c, [](const json& p) { return p["state"] == "tracking"; }, 30);
  const auto [line, body] = http(port, "POST", "/snapshot", R"({"scan":"from the page"})");
  ASSERT_EQ(line, "HTTP/1.1 200 OK") << body;
  EXPECT_EQ(json::parse(body)["scan"], "from the page");
  const json list = c.request(R"({"cmd":"snapshots"})");
  ASSERT_EQ(list["snapshots"].size(), 1u);
  EXPECT_EQ(list["snapshots"][0]["scan"], "from the page");
  EXPECT_EQ(http(port, "POST", "/snapshot", "[1,2]").first, "HTTP/1.1 400 Bad Request");
}

}  // namespace
}  // namespace vodom
