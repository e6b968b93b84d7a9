// Config parsing and printing, from one table of keys.
#include "daemon/config.h"

#include <fstream>
#include <iomanip>
#include <sstream>

namespace vodom {
namespace asio = boost::asio;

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

std::string join_list(const std::vector<std::string>& items) {
  std::string out;
  for (const std::string& item : items) out += (out.empty() ? "" : ", ") + item;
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
    std::ostringstream range;
    range << min << " to " << max;
    throw ConfigError("key '" + key + "': expected a number from " + range.str() + ", got '" + v + "'");
  }
  return x;
}

std::string number_text(double x) {
  std::ostringstream out;
  out << std::setprecision(12) << x;
  return out.str();
}

// Key builders: the member a key sets, its type and, for numbers, its range.
template <typename T>
ConfigKey text_key(const char* name, T Config::*member, const char* help) {
  return {name, help, [member](Config& c, const std::string& v) { c.*member = v; },
          [member](const Config& c) { return c.*member; }};
}

ConfigKey list_key(const char* name, std::vector<std::string> Config::*member, const char* help,
                   std::function<void(const std::string&)> check = {}) {
  return {name, help,
          [member, check](Config& c, const std::string& v) {
            std::vector<std::string> items = split_list(v);
            if (check)
              for (const std::string& item : items) check(item);
            c.*member = std::move(items);
          },
          [member](const Config& c) { return join_list(c.*member); }};
}

ConfigKey bool_key(const char* name, bool Config::*member, const char* help) {
  return {name, help, [name, member](Config& c, const std::string& v) { c.*member = parse_bool(name, v); },
          [member](const Config& c) { return std::string(c.*member ? "true" : "false"); }};
}

template <typename T>
ConfigKey number_key(const char* name, T Config::*member, double min, double max, const char* help) {
  return {name, help,
          [name, member, min, max](Config& c, const std::string& v) {
            c.*member = static_cast<T>(parse_number(name, v, min, max));
          },
          [member](const Config& c) { return number_text(static_cast<double>(c.*member)); }};
}

ConfigKey choice_key(const char* name, std::string Config::*member, std::vector<std::string> choices,
                     const char* help) {
  return {name, help,
          [name, member, choices](Config& c, const std::string& v) {
            for (const std::string& choice : choices) {
              if (v == choice) {
                c.*member = v;
                return;
              }
            }
            throw ConfigError(std::string("key '") + name + "': expected " + join_list(choices) + ", got '" + v +
                              "'");
          },
          [member](const Config& c) { return c.*member; }};
}

ConfigKey with_heading(ConfigKey key, const char* heading) {
  key.heading = heading;
  return key;
}

}  // namespace

const std::vector<ConfigKey>& config_keys() {
  static const std::vector<ConfigKey> keys = {
      text_key("source", &Config::source, "v4l2 | a sequence folder | synthetic:SCENARIO"),
      list_key("listen", &Config::listen, "comma-separated TCP addresses (use 0.0.0.0:7460 for the LAN)"),
      list_key("http", &Config::http,
               "the status page (a browser on the LAN: 0.0.0.0:7461); empty for none. Its snapshot button obeys 'allow'"),
      text_key("unix_socket", &Config::unix_socket, "empty for none"),
      text_key("state_dir", &Config::state_dir, "where the snapshot journal lives"),
      choice_key("profile", &Config::profile, {"default", "seed"},
                 "odometer profile: default (keyframe method) or seed (the thesis)"),
      number_key("threads", &Config::threads, 0, 64,
                 "threads the odometry may use for one frame (OpenCV's); 0: one per core. 1 leaves a core to "
                 "the rest of the rig, but holds 60 Hz at 1280x1024 only on a fast one"),
      text_key("alignment", &Config::alignment, "stereoAlign.yml (Tvl, Tlv); empty: scanner frame = odometer frame"),
      choice_key("snapshot_units", &Config::snapshot_units, {"mm", "m"},
                 "lengths of the ScannerPose.txt export: mm | m"),
      bool_key("loop", &Config::loop, "replays start over at their end"),
      bool_key("realtime", &Config::realtime, "replays are paced at their own frame rate"),
      text_key("synthetic_size", &Config::synthetic_size, "image size of synthetic:SCENARIO"),
      list_key("allow", &Config::allow,
               "who may send the control commands: snapshot, reset, set_origin, correct (the Unix socket always may)",
               [](const std::string& item) { parse_network(item); }),
      text_key("token", &Config::token, "when set, the control commands need {\"token\": \"...\"}"),
      number_key("control_per_s", &Config::control_per_s, 0, 1e6,
                 "control commands a second from one address (TCP, the status page), after"),
      number_key("control_burst", &Config::control_burst, 1, 1e6,
                 "  this many at once; beyond: `rate_limited`. 0 a second: no limit"),
      number_key("max_clients", &Config::max_clients, 1, 100000, "clients served at once"),
      number_key("max_line_bytes", &Config::max_line_bytes, 64, 1 << 30,
                 "a longer request line is an error and closes the connection"),
      number_key("idle_timeout_s", &Config::idle_timeout_s, 0.1, 1e7,
                 "a client with no request and no watch is closed after this"),
      number_key("max_output_bytes", &Config::max_output_bytes, 4096, 1 << 30,
                 "a client that stops reading is dropped past this backlog"),
      number_key("stall_timeout_s", &Config::stall_timeout_s, 0.1, 3600,
                 "no frame this long: state no_camera; no capture or odometry progress: no watchdog"),
      number_key("view_max_bytes", &Config::view_max_bytes, 4096, 1 << 28, "size limit of the `view` JPEG"),
      number_key("view_range_m", &Config::view_range_m, 0.1, 1e4,
                 "`view` draws features farther than this as out of range"),
      number_key("history_s", &Config::history_s, 1, 86400, "seconds of poses kept for `pose` at a given time (1.2 kB a frame: 600 s at 60 Hz is 43 MB)"),
      number_key("snapshot_settle_s", &Config::snapshot_settle_s, 0, 60,
                 "a snapshot waits at most this long for the rig to stand still, else `moving`"),
      number_key("snapshot_still_s", &Config::snapshot_still_s, 0.01, 60,
                 "still: every frame of this long tracking, and all within"),
      number_key("snapshot_still_mm", &Config::snapshot_still_mm, 0.001, 1e4,
                 "  this many millimetres of their mean position and"),
      number_key("snapshot_still_deg", &Config::snapshot_still_deg, 1e-4, 180, "  this many degrees of their mean rotation"),
      number_key("resume_within_s", &Config::resume_within_s, 0, 1e9,
                 "a restart this soon after the last saved pose continues from it (same epoch); 0: never"),
      with_heading(text_key("calibration", &Config::calibration, "the rig's stereoCalibration.yml"),
                   "cameras (source = v4l2)"),
      text_key("left_camera", &Config::left_camera,
               "the left camera: its USB serial, VID:PID:SERIAL, or a /dev/v4l/by-id path"),
      text_key("right_camera", &Config::right_camera,
               "the right camera, the same way (`vodom cameras` lists what is connected)"),
      text_key("camera_size", &Config::camera_size, "WIDTHxHEIGHT"),
      number_key("camera_fps", &Config::camera_fps, 0.1, 1000, "frames per second"),
      number_key("exposure_us", &Config::exposure_us, 0, 1e7,
                 "manual exposure in microseconds; 0: the camera's automatic exposure"),
      number_key("gain", &Config::gain, -1, 1e6, "manual gain; -1: the camera's own"),
      bool_key("flip", &Config::flip, "cameras mounted upside down: images rotated by 180 degrees"),
      number_key("pairing_tolerance_ms", &Config::pairing_tolerance_ms, 0, 1000,
                 "left/right stamps closer than this form a pair; 0: half a frame period"),
  };
  return keys;
}

void set_config_value(Config& c, const std::string& key, const std::string& value) {
  for (const ConfigKey& k : config_keys()) {
    if (key == k.name) {
      k.set(c, value);
      return;
    }
  }
  throw ConfigError("unknown key '" + key + "'");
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
  std::ostringstream out;
  out << "# /etc/vodom/vodomd.conf: every key with its default; uncomment to change.\n"
         "# \"key = value\", '#' starts a comment. 'vodomd --print-config' prints this file.\n\n";
  const Config defaults;
  for (const ConfigKey& k : config_keys()) {
    if (k.heading) out << "# --- " << k.heading << " ---\n";
    const std::string setting = std::string(k.name) + " = " + k.get(defaults);
    out << "# " << std::left << std::setw(30) << setting << (setting.size() >= 30 ? "  " : "") << k.help
        << "\n";
  }
  out << "\n# The scanner software asks from another host of the LAN: listen there too,\n"
         "# and let control commands (snapshot, reset) come from that host only, e.g.\n"
         "#   listen = 127.0.0.1:7460, 192.168.10.2:7460\n"
         "#   allow = 127.0.0.0/8, ::1/128, 192.168.10.20/32\n";
  return out.str();
}

std::pair<std::string, int> split_host_port(const std::string& text) {
  const auto colon = text.rfind(':');
  if (colon == std::string::npos)
    throw std::runtime_error("listen address '" + text + "' needs a port (HOST:PORT)");
  std::string host = text.substr(0, colon);
  if (host.size() >= 2 && host.front() == '[' && host.back() == ']') host = host.substr(1, host.size() - 2);
  int port = 0;
  try {
    port = std::stoi(text.substr(colon + 1));
  } catch (const std::exception&) {
    port = -1;
  }
  if (port < 0 || port > 65535) throw std::runtime_error("listen address '" + text + "' has a bad port");
  return {host, port};
}

Network parse_network(const std::string& text) {
  const bool v6 = text.find(':') != std::string::npos;
  const std::string spec = text.find('/') == std::string::npos ? text + (v6 ? "/128" : "/32") : text;
  boost::system::error_code ec;
  if (v6) {
    const auto net = asio::ip::make_network_v6(spec, ec);
    if (!ec) return net;
  } else {
    const auto net = asio::ip::make_network_v4(spec, ec);
    if (!ec) return net;
  }
  throw ConfigError("'" + text + "' is not an address or network (" + ec.message() + ")");
}

bool network_contains(const Network& network, const asio::ip::address& address) {
  asio::ip::address a = address;
  if (a.is_v6() && a.to_v6().is_v4_mapped()) a = asio::ip::make_address_v4(asio::ip::v4_mapped, a.to_v6());
  if (const auto* v4 = std::get_if<asio::ip::network_v4>(&network)) {
    return a.is_v4() && asio::ip::network_v4(a.to_v4(), v4->prefix_length()).network() == v4->network();
  }
  const auto& v6 = std::get<asio::ip::network_v6>(network);
  return a.is_v6() && asio::ip::network_v6(a.to_v6(), v6.prefix_length()).network() == v6.network();
}

}  // namespace vodom
