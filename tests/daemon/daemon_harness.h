// Runs a real vodomd child process for the tests: its own state folder, a
// free loopback port, a NOTIFY_SOCKET the test reads, SIGTERM or SIGKILL.
#pragma once

#include <sys/types.h>

#include <chrono>
#include <functional>
#include <nlohmann/json.hpp>

#include "core/types.h"
#include <string>
#include <vector>

namespace vodom::test {

// A connected line client (blocking, with a receive timeout).
class LineClient {
 public:
  // Connects to 127.0.0.1:port, optionally from a given local address.
  LineClient(int port, const std::string& bind_address = "", int receive_buffer = 0);
  explicit LineClient(const std::string& unix_path);
  ~LineClient();
  LineClient(const LineClient&) = delete;
  LineClient& operator=(const LineClient&) = delete;

  bool send_raw(const std::string& bytes);
  // One line, or "" on timeout / EOF.
  std::string read_line(double timeout_s = 5.0);
  nlohmann::json request(const std::string& line, double timeout_s = 5.0);
  nlohmann::json read_json(double timeout_s = 5.0);
  bool closed_by_peer(double timeout_s);
  int fd() const { return fd_; }

 private:
  int fd_ = -1;
  std::string buffer_;
};

class Daemon {
 public:
  // Starts vodomd (or `program` of the build's bin/, which runs vodomd_main)
  // with these extra arguments (and no status page unless they set `http`);
  // waits for READY=1.
  Daemon(const std::string& state_dir, std::vector<std::string> args, double watchdog_s = 0,
         const std::string& program = "vodomd");
  ~Daemon();
  Daemon(const Daemon&) = delete;
  Daemon& operator=(const Daemon&) = delete;

  int port() const { return port_; }
  pid_t pid() const { return pid_; }
  const std::string& unix_socket() const { return unix_socket_; }
  bool ready() const { return ready_; }
  // Messages received on the notify socket since the last call.
  std::vector<std::string> notifications(double wait_s = 0);
  void kill_hard();           // SIGKILL
  int stop();                 // SIGTERM, returns the exit status
  bool running();
  const std::string& log_path() const { return log_; }
  std::string log_text() const;

 private:
  pid_t pid_ = -1;
  int port_ = 0;
  int notify_fd_ = -1;
  std::string notify_path_, unix_socket_, log_;
  bool ready_ = false;
};

// A small tmpfs mounted at `where` (created if needed): a real file system
// that fills up, or turns read-only on remount. Mounting needs root; where
// it cannot be had, mounted() is false and the test skips. Unmounted when it goes.
class SmallDisk {
 public:
  SmallDisk(const std::string& where, const std::string& size = "256k");
  ~SmallDisk();
  SmallDisk(const SmallDisk&) = delete;
  SmallDisk& operator=(const SmallDisk&) = delete;
  bool mounted() const { return mounted_; }
  bool remount(bool read_only);
  // Writes a file `name` until the disk is full; returns its path.
  std::string fill(const std::string& name) const;

 private:
  std::string path_;
  bool mounted_ = false;
};

int free_port();
// A 4x4 pose of a reply (rows of numbers).
Pose pose_of(const nlohmann::json& rows);
// Polls `done` every few milliseconds until it holds or `timeout_s` passes;
// true when it held. Callers assert on it, so that a timeout fails loudly.
bool wait_until(const std::function<bool()>& done, double timeout_s);
// Polls `pose` until the condition on the reply holds; a timeout is a test
// failure (with the last reply in the message), and the last reply is returned.
nlohmann::json wait_for_pose(LineClient& c, const std::function<bool(const nlohmann::json&)>& done, double timeout_s);

}  // namespace vodom::test
