// vodomd's configuration: a "key = value" file with # comments, every key
// with a default, unknown keys rejected by name; flags override the file.
// One table (config_keys) holds every key: it parses, and it prints the
// reference that `vodomd --print-config` shows and systemd/vodomd.conf ships.
#pragma once

#include <utility>  // before Asio: Boost 1.74 with C++20 needs it (std::exchange)
#include <boost/asio/ip/address.hpp>
#include <boost/asio/ip/network_v4.hpp>
#include <boost/asio/ip/network_v6.hpp>
#include <cstdint>
#include <functional>
#include <stdexcept>
#include <string>
#include <variant>
#include <vector>

namespace vodom {

class ConfigError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

struct Config {
  std::string source = "v4l2";  // v4l2 | DIR | synthetic:SCENARIO
  std::vector<std::string> listen = {"127.0.0.1:7460"};
  std::vector<std::string> http = {"127.0.0.1:7461"};  // the status page; empty: none
  std::string unix_socket = "/run/vodomd/vodomd.sock";  // empty: none
  std::string state_dir = "/var/lib/vodomd";
  std::string profile = "default";
  std::string alignment;              // stereoAlign.yml; empty: scanner = odometer
  std::string snapshot_units = "mm";  // ScannerPose.txt lengths: mm | m
  bool loop = false;                  // replays start over at the end
  bool realtime = false;              // replays paced at their own frame rate
  std::string synthetic_size = "640x512";
  std::vector<std::string> allow = {"127.0.0.0/8", "::1/128"};  // control commands from these
  std::string token;                                            // when set, control commands need it
  double control_per_s = 2;  // control commands a second per address, after a burst of
  int control_burst = 10;    // this many (0 per second: no limit)
  int max_clients = 64;
  std::size_t max_line_bytes = 65536;
  double idle_timeout_s = 600;             // no request and no watch for this long: closed
  std::size_t max_output_bytes = 4 << 20;  // queued for one client before it is dropped
  double stall_timeout_s = 5;              // no progress for this long: no_camera, and no watchdog
  std::size_t view_max_bytes = 1 << 20;    // JPEG size limit of `view`
  double view_range_m = 9.0;               // `view` draws features farther than this as out of range
  double history_s = 600;                  // poses kept for `pose` at a given time
  int threads = 0;                         // the odometry's threads per frame (OpenCV's); 0: one per core
  double snapshot_settle_s = 2;            // a snapshot waits this long at most for the rig to be still
  double snapshot_still_s = 0.3;           // still: this long, every frame tracking and within
  double snapshot_still_mm = 3;            //   this distance and
  double snapshot_still_deg = 0.2;         //   this angle of the mean pose
  double resume_within_s = 60;             // a restart this soon after the last pose continues from it
  // Cameras (source = v4l2).
  std::string calibration = "/etc/vodom/stereoCalibration.yml";
  std::string left_camera, right_camera;  // serial, VID:PID:SERIAL, or a /dev/v4l/by-id path
  std::string camera_size = "1280x1024";
  double camera_fps = 60;
  double exposure_us = 0;           // 0: the camera's automatic exposure
  int gain = -1;                    // -1: the camera's own
  bool flip = false;                // cameras mounted upside down
  double pairing_tolerance_ms = 0;  // 0: half a frame period
};

// One key of the table: how it is parsed and printed.
struct ConfigKey {
  const char* name;
  const char* help;
  std::function<void(Config&, const std::string&)> set;  // throws ConfigError
  std::function<std::string(const Config&)> get;
  const char* heading = nullptr;  // a section title printed before the key
};
const std::vector<ConfigKey>& config_keys();

// Reads a config file; throws ConfigError naming the file, line and key.
Config load_config(const std::string& path, Config base = {});
// Sets one key from text (file line or flag); throws ConfigError.
void set_config_value(Config& config, const std::string& key, const std::string& value);
// Every key with its default and what it does, as a config file of comments:
// what `vodomd --print-config` prints and systemd/vodomd.conf holds.
std::string config_reference();

// "HOST:PORT" or "[V6]:PORT"; throws std::runtime_error naming the address.
std::pair<std::string, int> split_host_port(const std::string& text);

// The `allow` list: addresses and networks (Asio's parsers); an address alone
// is a network of one.
using Network = std::variant<boost::asio::ip::network_v4, boost::asio::ip::network_v6>;
// Throws ConfigError naming the entry.
Network parse_network(const std::string& text);
// A v4-mapped v6 address counts as its v4 address.
bool network_contains(const Network& network, const boost::asio::ip::address& address);

}  // namespace vodom
