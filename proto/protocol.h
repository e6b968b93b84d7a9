// The wire format of vodomd (docs/api.md): one JSON object per line
// both ways. Parsing a line gives a typed request or a typed error; replies
// are built here. No sockets, no threads.
#pragma once

#include <array>
#include <cstdint>
#include <optional>
#include <string>
#include <string_view>
#include <variant>
#include <vector>

#include <nlohmann/json.hpp>

namespace vodom::proto {

constexpr int kProtocolMajor = 1;
constexpr int kProtocolMinor = 8;

enum class Command { pose, snapshot, snapshots, reset, health, watch, version, help, view, set_origin, correct };

const char* to_string(Command command);
// Commands that change state: allowed only to trusted clients.
bool is_control(Command command);

struct Request {
  Command command = Command::pose;
  nlohmann::ordered_json id;                 // echoed in the reply; null when absent
  std::optional<std::string> label;  // snapshot: "scan"
  std::optional<std::int64_t> since; // snapshots: sequence numbers above this
  std::string format = "json";       // snapshots: "json" or "text" (ScannerPose.txt)
  std::int64_t limit = 500;          // snapshots: at most this many per reply ("more" says if there are others)
  bool enable = true;                // watch
  double rate_hz = 10.0;             // watch
  std::optional<std::string> token;  // for control commands when a token is configured
  bool wait = true;                  // snapshot: wait until the rig is still
  // pose: the time asked for, on this clock ("t_source", "t_monotonic" or
  // "t_wall"), in integer nanoseconds; unset: the latest pose.
  std::optional<std::string> time_base;
  std::int64_t t_ns = 0;
  std::optional<std::array<double, 16>> T_site_scanner;  // set_origin: row-major 4x4
  std::optional<std::int64_t> seq;                      // correct: the snapshot
  std::optional<std::array<double, 16>> T_scanner;      // correct: where it really was, row-major 4x4
};

struct Error {
  std::string code;     // stable, for programs: invalid_json, unknown_command, bad_argument, ...
  std::string message;  // for people
  nlohmann::ordered_json id;
  nlohmann::ordered_json details = nlohmann::ordered_json::object();  // more fields of the error object
};

using ParseResult = std::variant<Request, Error>;

// Parses one line (without its newline). A bare word line ("pose",
// "watch on", "snapshot hall-3") is the same request as its JSON form.
ParseResult parse_request(std::string_view line);

// {"class":…,"ok":true,"id":…, fields…}
nlohmann::ordered_json ok_reply(const std::string& cls, const nlohmann::ordered_json& id, nlohmann::ordered_json fields = nlohmann::ordered_json::object());
// {"class":"error","ok":false,"id":…,"error":{"code":…,"message":…}}
nlohmann::ordered_json error_reply(const Error& error);
// The banner sent on connect.
nlohmann::ordered_json banner(const std::string& version);
// The line as sent: compact JSON and a newline.
std::string to_line(const nlohmann::ordered_json& reply);

// The `help` reply's list.
std::vector<std::pair<std::string, std::string>> command_help();

}  // namespace vodom::proto
