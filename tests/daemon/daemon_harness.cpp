// Implementation of the vodomd test harness with plain POSIX calls.
#include "tests/daemon/daemon_harness.h"

#include <arpa/inet.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <poll.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <random>
#include <stdexcept>
#include <thread>

#include <gtest/gtest.h>

#include "tests/support/test_support.h"

namespace vodom::test {

namespace {
// The waits below detect a hang, they do not measure speed: the sanitizers'
// build runs a few times slower, beside other tests, and gets three times
// as long (systemd's 10 s to stop becomes 30 s there).
#if defined(__SANITIZE_ADDRESS__)
constexpr double kSlowdown = 3;
#else
constexpr double kSlowdown = 1;
#endif
std::chrono::steady_clock::time_point deadline_after(double timeout_s) {
  return std::chrono::steady_clock::now() +
         std::chrono::duration_cast<std::chrono::steady_clock::duration>(
             std::chrono::duration<double>(kSlowdown * timeout_s));
}
}  // namespace


Pose pose_of(const nlohmann::json& m) {
  Pose T = Pose::Identity();
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) T.matrix()(r, c) = m[r][c].get<double>();
  return T;
}

int free_port() {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  ::bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof a);
  socklen_t len = sizeof a;
  ::getsockname(fd, reinterpret_cast<sockaddr*>(&a), &len);
  const int port = ntohs(a.sin_port);
  ::close(fd);
  return port;
}

LineClient::LineClient(int port, const std::string& bind_address, int receive_buffer) {
  fd_ = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
  if (receive_buffer > 0) ::setsockopt(fd_, SOL_SOCKET, SO_RCVBUF, &receive_buffer, sizeof receive_buffer);
  if (!bind_address.empty()) {
    sockaddr_in local{};
    local.sin_family = AF_INET;
    inet_pton(AF_INET, bind_address.c_str(), &local.sin_addr);
    if (::bind(fd_, reinterpret_cast<sockaddr*>(&local), sizeof local) != 0) throw std::runtime_error("bind failed");
  }
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_port = htons(static_cast<std::uint16_t>(port));
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  if (::connect(fd_, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0) {
    ::close(fd_);
    fd_ = -1;
    throw std::runtime_error(std::string("connect failed: ") + std::strerror(errno));
  }
}

LineClient::LineClient(const std::string& unix_path) {
  fd_ = ::socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
  sockaddr_un a{};
  a.sun_family = AF_UNIX;
  std::strncpy(a.sun_path, unix_path.c_str(), sizeof a.sun_path - 1);
  if (::connect(fd_, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0) {
    ::close(fd_);
    fd_ = -1;
    throw std::runtime_error(std::string("connect failed: ") + std::strerror(errno));
  }
}

LineClient::~LineClient() {
  if (fd_ >= 0) ::close(fd_);
}

bool LineClient::send_raw(const std::string& bytes) {
  std::size_t sent = 0;
  while (sent < bytes.size()) {
    const ssize_t n = ::send(fd_, bytes.data() + sent, bytes.size() - sent, MSG_NOSIGNAL);
    if (n <= 0) return false;
    sent += static_cast<std::size_t>(n);
  }
  return true;
}

std::string LineClient::read_line(double timeout_s) {
  const auto deadline = deadline_after(timeout_s);
  for (;;) {
    const auto nl = buffer_.find('\n');
    if (nl != std::string::npos) {
      std::string line = buffer_.substr(0, nl);
      buffer_.erase(0, nl + 1);
      return line;
    }
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - std::chrono::steady_clock::now());
    if (left.count() <= 0) return "";
    pollfd p{fd_, POLLIN, 0};
    if (::poll(&p, 1, static_cast<int>(left.count())) <= 0) return "";
    char chunk[65536];
    const ssize_t n = ::recv(fd_, chunk, sizeof chunk, 0);
    if (n <= 0) return "";
    buffer_.append(chunk, static_cast<std::size_t>(n));
  }
}

nlohmann::json LineClient::read_json(double timeout_s) {
  const std::string line = read_line(timeout_s);
  if (line.empty()) return nullptr;
  return nlohmann::json::parse(line, nullptr, false);
}

nlohmann::json LineClient::request(const std::string& line, double timeout_s) {
  if (!send_raw(line + "\n")) return nullptr;
  return read_json(timeout_s);
}

bool LineClient::closed_by_peer(double timeout_s) {
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::duration<double>(timeout_s);
  while (std::chrono::steady_clock::now() < deadline) {
    pollfd p{fd_, POLLIN, 0};
    if (::poll(&p, 1, 50) > 0) {
      char chunk[65536];
      const ssize_t n = ::recv(fd_, chunk, sizeof chunk, 0);
      if (n <= 0) return true;
    }
  }
  return false;
}

Daemon::Daemon(const std::string& state_dir, std::vector<std::string> args, double watchdog_s,
               const std::string& program) {
  port_ = free_port();
  unix_socket_ = state_dir + "/vodomd.sock";
  notify_path_ = state_dir + "/notify.sock";
  log_ = state_dir + "/vodomd.log";
  ::mkdir(state_dir.c_str(), 0755);
  notify_fd_ = ::socket(AF_UNIX, SOCK_DGRAM | SOCK_CLOEXEC, 0);
  sockaddr_un a{};
  a.sun_family = AF_UNIX;
  std::strncpy(a.sun_path, notify_path_.c_str(), sizeof a.sun_path - 1);
  ::unlink(notify_path_.c_str());
  if (::bind(notify_fd_, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0) throw std::runtime_error("notify bind failed");

  // No status page unless the test asks for one (its default port would be
  // shared by the daemons of tests running side by side).
  std::vector<std::string> argv = {binary(program).string(), "--listen", "127.0.0.1:" + std::to_string(port_),
                                   "--unix-socket", unix_socket_, "--state-dir", state_dir, "--set", "http="};
  argv.insert(argv.end(), args.begin(), args.end());
  pid_ = ::fork();
  if (pid_ == 0) {
    const int log_fd = ::open(log_.c_str(), O_WRONLY | O_CREAT | O_APPEND, 0644);
    ::dup2(log_fd, 2);
    ::dup2(log_fd, 1);
    ::setenv("NOTIFY_SOCKET", notify_path_.c_str(), 1);
    if (watchdog_s > 0) ::setenv("WATCHDOG_USEC", std::to_string(static_cast<long long>(watchdog_s * 1e6)).c_str(), 1);
    ::unsetenv("WATCHDOG_PID");
    std::vector<char*> cargs;
    for (auto& s : argv) cargs.push_back(s.data());
    cargs.push_back(nullptr);
    ::execv(cargs[0], cargs.data());
    ::_exit(127);
  }
  const auto deadline = deadline_after(30);
  while (!ready_ && std::chrono::steady_clock::now() < deadline && running()) {
    for (const std::string& m : notifications(0.1)) {
      if (m.find("READY=1") != std::string::npos) ready_ = true;
    }
  }
}

Daemon::~Daemon() {
  if (pid_ > 0 && running()) stop();
  if (notify_fd_ >= 0) ::close(notify_fd_);
}

std::vector<std::string> Daemon::notifications(double wait_s) {
  std::vector<std::string> out;
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::duration<double>(wait_s);
  do {
    pollfd p{notify_fd_, POLLIN, 0};
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - std::chrono::steady_clock::now());
    if (::poll(&p, 1, std::max<int>(0, static_cast<int>(left.count()))) > 0) {
      char buf[4096];
      const ssize_t n = ::recv(notify_fd_, buf, sizeof buf, 0);
      if (n > 0) out.emplace_back(buf, static_cast<std::size_t>(n));
    }
  } while (std::chrono::steady_clock::now() < deadline);
  return out;
}

std::string Daemon::log_text() const {
  std::ifstream in(log_);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

bool Daemon::running() {
  if (pid_ <= 0) return false;
  int status = 0;
  const pid_t r = ::waitpid(pid_, &status, WNOHANG);
  if (r == pid_) {
    pid_ = -1;
    return false;
  }
  return true;
}

void Daemon::kill_hard() {
  if (pid_ <= 0) return;
  ::kill(pid_, SIGKILL);
  int status = 0;
  ::waitpid(pid_, &status, 0);
  pid_ = -1;
}

int Daemon::stop() {
  if (pid_ <= 0) return -1;
  ::kill(pid_, SIGTERM);
  int status = 0;
  // systemd gives it 10 s (TimeoutStopSec).
  const int kStopSeconds = static_cast<int>(10 * kSlowdown);
  for (int i = 0; i < kStopSeconds * 100; ++i) {
    if (::waitpid(pid_, &status, WNOHANG) == pid_) {
      pid_ = -1;
      return WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  // Say where it hangs before it is killed: every thread's stack (where gdb
  // is installed) and the end of its log.
  const std::string stacks = "gdb -p " + std::to_string(pid_) +
                             " -batch -ex 'thread apply all bt 25' 2>/dev/null | grep -E '^(Thread|#)' >&2";
  std::fprintf(stderr, "vodomd (pid %d) did not stop within %d s of SIGTERM; its threads:\n", static_cast<int>(pid_),
               kStopSeconds);
  if (std::system("command -v gdb >/dev/null") == 0) (void)std::system(stacks.c_str());
  const std::string log = log_text();
  std::fprintf(stderr, "its log ends:\n%s\n", log.substr(log.size() > 3000 ? log.size() - 3000 : 0).c_str());
  kill_hard();
  return -2;
}

SmallDisk::SmallDisk(const std::string& where, const std::string& size) : path_(where) {
  std::filesystem::create_directories(path_);
  mounted_ = ::geteuid() == 0 &&
             std::system(("mount -t tmpfs -o size=" + size + " tmpfs '" + path_ + "' 2>/dev/null").c_str()) == 0;
}

SmallDisk::~SmallDisk() {
  if (mounted_) (void)std::system(("umount -l '" + path_ + "'").c_str());
}

bool SmallDisk::remount(bool read_only) {
  return mounted_ &&
         std::system(("mount -o remount," + std::string(read_only ? "ro" : "rw") + " '" + path_ + "'").c_str()) == 0;
}

std::string SmallDisk::fill(const std::string& name) const {
  const std::string file = path_ + "/" + name;
  const int fd = ::open(file.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0640);
  if (fd < 0) return file;
  const std::string block(4096, 'x');
  // Whole blocks first, then single bytes into the last one.
  while (::write(fd, block.data(), block.size()) > 0) {
  }
  while (::write(fd, block.data(), 1) > 0) {
  }
  ::close(fd);
  return file;
}

bool wait_until(const std::function<bool()>& done, double timeout_s) {
  const auto deadline = deadline_after(timeout_s);
  while (std::chrono::steady_clock::now() < deadline) {
    if (done()) return true;
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  return done();
}

nlohmann::json wait_for_pose(LineClient& c, const std::function<bool(const nlohmann::json&)>& done, double timeout_s) {
  const auto deadline = deadline_after(timeout_s);
  nlohmann::json last;
  while (std::chrono::steady_clock::now() < deadline) {
    last = c.request("pose");
    if (!last.is_null() && done(last)) return last;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  ADD_FAILURE() << "no pose report met the condition within " << kSlowdown * timeout_s
                << " s; the last one: " << last.dump();
  return last;
}

}  // namespace vodom::test
