// vodomd's configuration: a "key = value" file with # comments, every key
// with a default, unknown keys rejected by name; flags override the file.
#pragma once

#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

namespace vodom {

class ConfigError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

struct Cidr {
  bool v6 = false;
  unsigned char bytes[16] = {};
  int prefix = 0;
};
// "127.0.0.1/32", "10.0.0.0/8", "::1/128", or an address alone (full prefix).
Cidr parse_cidr(const std::string& text);
bool cidr_contains(const Cidr& net, const unsigned char* address, bool v6);

struct Config {
  std::string source = "v4l2";  // v4l2 | DIR | synthetic:SCENARIO
  std::vector<std::string> listen = {"127.0.0.1:7460"};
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
  int max_clients = 64;
  std::size_t max_line_bytes = 65536;
  double idle_timeout_s = 600;             // no request and no watch for this long: closed
  std::size_t max_output_bytes = 4 << 20;  // queued for one client before it is dropped
  double stall_timeout_s = 5;              // no progress for this long stops the watchdog
  std::size_t view_max_bytes = 1 << 20;    // JPEG size limit of `view`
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

// Reads a config file; throws ConfigError naming the file, line and key.
Config load_config(const std::string& path, Config base = {});
// Sets one key from text (file line or flag); throws ConfigError.
void set_config_value(Config& config, const std::string& key, const std::string& value);
// The documented keys, for --help and the default config.
std::string config_reference();

}  // namespace vodom
