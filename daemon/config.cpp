// Config parsing.
#include "daemon/config.h"

#include <arpa/inet.h>

#include <fstream>
#include <sstream>

namespace vodom {
namespace {

std::string trim(const std::string& s) {
  const auto a = s.find_first_not_of(" \t\r");
  if (a == std::string::npos) return "";
  const auto b = s.find_last_not_of(" \t\r");
  return s.substr(a, b - a + 1);
}

std::vector<std::string> split_list(const std::string& value) {
  std::vector<std::string> out;
  std::string item;
  std::istringstream in(value);
  while (std::getline(in, item, ',')) {
    item = trim(item);
    if (!item.empty()) out.push_back(item);
  }
  return out;
}

bool parse_bool(const std::string& key, const std::string& v) {
  if (v == "true" || v == "yes" || v == "on" || v == "1") return true;
  if (v == "false" || v == "no" || v == "off" || v == "0") return false;
  throw ConfigError("key '" + key + "': expected true or false, got '" + v + "'");
}

double parse_number(const std::string& key, const std::string& v, double min, double max) {
  std::size_t used = 0;
  double x = 0;
  try {
    x = std::stod(v, &used);
  } catch (const std::exception&) {
    used = 0;
  }
  if (used != v.size() || !(x >= min && x <= max)) {
    throw ConfigError("key '" + key + "': expected a number from " + std::to_string(min) + " to " +
                      std::to_string(max) + ", got '" + v + "'");
  }
  return x;
}

}  // namespace

Cidr parse_cidr(const std::string& text) {
  Cidr c;
  const auto slash = text.find('/');
  const std::string address = text.substr(0, slash);
  c.v6 = address.find(':') != std::string::npos;
  if (inet_pton(c.v6 ? AF_INET6 : AF_INET, address.c_str(), c.bytes) != 1) {
    throw ConfigError("'" + text + "' is not an address or CIDR block");
  }
  const int max_prefix = c.v6 ? 128 : 32;
  c.prefix = max_prefix;
  if (slash != std::string::npos) {
    const std::string p = text.substr(slash + 1);
    std::size_t used = 0;
    try {
      c.prefix = std::stoi(p, &used);
    } catch (const std::exception&) {
      used = 0;
    }
    if (used != p.size() || p.empty() || c.prefix < 0 || c.prefix > max_prefix) {
      throw ConfigError("'" + text + "' has a bad prefix length");
    }
  }
  return c;
}

bool cidr_contains(const Cidr& net, const unsigned char* address, bool v6) {
  if (net.v6 != v6) return false;
  int bits = net.prefix;
  for (int i = 0; bits > 0; ++i, bits -= 8) {
    const unsigned char mask = bits >= 8 ? 0xFF : static_cast<unsigned char>(0xFF << (8 - bits));
    if ((address[i] & mask) != (net.bytes[i] & mask)) return false;
  }
  return true;
}

void set_config_value(Config& c, const std::string& key, const std::string& value) {
  if (key == "source") {
    c.source = value;
  } else if (key == "listen") {
    c.listen = split_list(value);
  } else if (key == "unix_socket") {
    c.unix_socket = value;
  } else if (key == "state_dir") {
    c.state_dir = value;
  } else if (key == "profile") {
    c.profile = value;
  } else if (key == "alignment") {
    c.alignment = value;
  } else if (key == "snapshot_units") {
    if (value != "mm" && value != "m")
      throw ConfigError("key 'snapshot_units': expected mm or m, got '" + value + "'");
    c.snapshot_units = value;
  } else if (key == "loop") {
    c.loop = parse_bool(key, value);
  } else if (key == "realtime") {
    c.realtime = parse_bool(key, value);
  } else if (key == "synthetic_size") {
    c.synthetic_size = value;
  } else if (key == "allow") {
    c.allow = split_list(value);
    for (const auto& a : c.allow) parse_cidr(a);
  } else if (key == "token") {
    c.token = value;
  } else if (key == "max_clients") {
    c.max_clients = static_cast<int>(parse_number(key, value, 1, 100000));
  } else if (key == "max_line_bytes") {
    c.max_line_bytes = static_cast<std::size_t>(parse_number(key, value, 64, 1 << 30));
  } else if (key == "idle_timeout_s") {
    c.idle_timeout_s = parse_number(key, value, 0.1, 1e7);
  } else if (key == "max_output_bytes") {
    c.max_output_bytes = static_cast<std::size_t>(parse_number(key, value, 4096, 1 << 30));
  } else if (key == "stall_timeout_s") {
    c.stall_timeout_s = parse_number(key, value, 0.1, 3600);
  } else if (key == "view_max_bytes") {
    c.view_max_bytes = static_cast<std::size_t>(parse_number(key, value, 4096, 1 << 28));
  } else if (key == "calibration") {
    c.calibration = value;
  } else if (key == "left_camera") {
    c.left_camera = value;
  } else if (key == "right_camera") {
    c.right_camera = value;
  } else if (key == "camera_size") {
    c.camera_size = value;
  } else if (key == "camera_fps") {
    c.camera_fps = parse_number(key, value, 0.1, 1000);
  } else if (key == "exposure_us") {
    c.exposure_us = parse_number(key, value, 0, 1e7);
  } else if (key == "gain") {
    c.gain = static_cast<int>(parse_number(key, value, -1, 1e6));
  } else if (key == "flip") {
    c.flip = parse_bool(key, value);
  } else if (key == "pairing_tolerance_ms") {
    c.pairing_tolerance_ms = parse_number(key, value, 0, 1000);
  } else {
    throw ConfigError("unknown key '" + key + "'");
  }
}

Config load_config(const std::string& path, Config base) {
  std::ifstream in(path);
  if (!in) throw ConfigError(path + ": cannot open the config file");
  std::string line;
  int n = 0;
  while (std::getline(in, line)) {
    ++n;
    const auto hash = line.find('#');
    if (hash != std::string::npos) line = line.substr(0, hash);
    line = trim(line);
    if (line.empty()) continue;
    const auto eq = line.find('=');
    if (eq == std::string::npos) {
      throw ConfigError(path + ":" + std::to_string(n) + ": expected 'key = value'");
    }
    try {
      set_config_value(base, trim(line.substr(0, eq)), trim(line.substr(eq + 1)));
    } catch (const ConfigError& e) {
      throw ConfigError(path + ":" + std::to_string(n) + ": " + e.what());
    }
  }
  return base;
}

std::string config_reference() {
  return R"(# vodomd configuration: "key = value", '#' starts a comment.
# source = v4l2                 v4l2 | a sequence folder | synthetic:SCENARIO
# listen = 127.0.0.1:7460       comma-separated TCP addresses (use 0.0.0.0:7460 for the LAN)
# unix_socket = /run/vodomd/vodomd.sock   empty for none
# state_dir = /var/lib/vodomd   where the snapshot journal lives
# profile = default             odometer profile: default or seed (the thesis)
# alignment =                   stereoAlign.yml (Tvl, Tlv); empty: scanner frame = odometer frame
# snapshot_units = mm           lengths of the ScannerPose.txt export: mm | m
# loop = false                  replays start over at their end
# realtime = false              replays are paced at their own frame rate
# synthetic_size = 640x512      image size of synthetic:SCENARIO
# allow = 127.0.0.0/8, ::1/128  who may send snapshot/reset (the Unix socket always may)
# token =                       when set, snapshot/reset need {"token": "..."}
# max_clients = 64
# max_line_bytes = 65536        a longer request line is an error and closes the connection
# idle_timeout_s = 600          a client with no request and no watch is closed after this
# max_output_bytes = 4194304    a client that stops reading is dropped past this backlog
# stall_timeout_s = 5           no capture or odometry progress this long: watchdog stops
# view_max_bytes = 1048576      size limit of the `view` JPEG
# --- cameras (source = v4l2) ---
# calibration = /etc/vodom/stereoCalibration.yml
# left_camera =                 the left camera: its USB serial, VID:PID:SERIAL, or a /dev/v4l/by-id path
# right_camera =                the right camera, the same way (`vodom cameras` lists what is connected)
# camera_size = 1280x1024
# camera_fps = 60
# exposure_us = 0               manual exposure in microseconds; 0: the camera's automatic exposure
# gain = -1                     manual gain; -1: the camera's own
# flip = false                  cameras mounted upside down: images rotated by 180 degrees
# pairing_tolerance_ms = 0      left/right stamps closer than this form a pair; 0: half a frame period
)";
}

}  // namespace vodom
