// Request parsing and reply building for the line protocol.
#include "proto/protocol.h"

#include <cmath>
#include <sstream>

namespace vodom::proto {
namespace {

struct Name {
  const char* text;
  Command command;
};
constexpr Name kNames[] = {{"pose", Command::pose},       {"snapshot", Command::snapshot},
                           {"snapshots", Command::snapshots}, {"reset", Command::reset},
                           {"health", Command::health},   {"watch", Command::watch},
                           {"version", Command::version}, {"help", Command::help},
                           {"view", Command::view},       {"set_origin", Command::set_origin},
                           {"correct", Command::correct}};

std::optional<Command> command_named(const std::string& name) {
  for (const Name& n : kNames)
    if (name == n.text) return n.command;
  return std::nullopt;
}

Error error(std::string code, std::string message, nlohmann::ordered_json id = nullptr) {
  return Error{std::move(code), std::move(message), std::move(id), nlohmann::ordered_json::object()};
}

bool valid_utf8(std::string_view s) {
  std::size_t i = 0;
  while (i < s.size()) {
    const auto c = static_cast<unsigned char>(s[i]);
    std::size_t extra = 0;
    if (c < 0x80) {
      extra = 0;
    } else if ((c >> 5) == 0x6) {
      extra = 1;
    } else if ((c >> 4) == 0xE) {
      extra = 2;
    } else if ((c >> 3) == 0x1E) {
      extra = 3;
    } else {
      return false;
    }
    if (i + extra >= s.size() && extra > 0) return false;
    for (std::size_t k = 1; k <= extra; ++k) {
      if ((static_cast<unsigned char>(s[i + k]) >> 6) != 0x2) return false;
    }
    i += extra + 1;
  }
  return true;
}

ParseResult parse_words(std::string_view line) {
  std::istringstream in{std::string(line)};
  std::string word;
  in >> word;
  const auto command = command_named(word);
  if (!command) {
    return error("unknown_command", "unknown command '" + word + "' (try 'help')");
  }
  Request r;
  r.command = *command;
  std::string rest;
  std::getline(in, rest);
  const auto first = rest.find_first_not_of(" \t");
  rest = first == std::string::npos ? "" : rest.substr(first);
  while (!rest.empty() && (rest.back() == ' ' || rest.back() == '\t')) rest.pop_back();
  switch (r.command) {
    case Command::snapshot:
      if (!rest.empty()) r.label = rest;
      break;
    case Command::watch:
      if (rest.empty() || rest == "on") {
        r.enable = true;
      } else if (rest == "off") {
        r.enable = false;
      } else {
        return error("bad_argument", "watch takes 'on' or 'off'");
      }
      break;
    case Command::snapshots:
      if (rest == "text") {
        r.format = "text";
      } else if (!rest.empty()) {
        return error("bad_argument", "snapshots takes nothing or 'text'");
      }
      break;
    case Command::set_origin:
      return error("bad_argument",
                   "set_origin takes a pose: {\"cmd\":\"set_origin\",\"T_site_scanner\":[[...],[...],[...],[...]]}");
    case Command::correct:
      return error("bad_argument",
                   "correct takes a snapshot and a pose: {\"cmd\":\"correct\",\"seq\":N,\"T_scanner\":[[...],[...],[...],[...]]}");
    default:
      if (!rest.empty()) return error("bad_argument", std::string(to_string(r.command)) + " takes no argument");
  }
  return r;
}

}  // namespace

const char* to_string(Command command) {
  for (const Name& n : kNames)
    if (n.command == command) return n.text;
  return "unknown";
}

bool is_control(Command command) {
  return command == Command::snapshot || command == Command::reset || command == Command::set_origin ||
         command == Command::correct;
}

ParseResult parse_request(std::string_view line) {
  while (!line.empty() && (line.back() == '\r' || line.back() == ' ' || line.back() == '\t')) line.remove_suffix(1);
  while (!line.empty() && (line.front() == ' ' || line.front() == '\t')) line.remove_prefix(1);
  if (line.empty()) return error("empty_request", "empty line (send a JSON object or a command word)");
  if (!valid_utf8(line)) return error("invalid_json", "the line is not valid UTF-8");
  if (line.front() != '{') {
    if (line.front() == '[' || line.front() == '"' || line.front() == '-' || std::isdigit(static_cast<unsigned char>(line.front()))) {
      return error("not_an_object", "a request is a JSON object such as {\"cmd\":\"pose\"}");
    }
    return parse_words(line);
  }
  nlohmann::ordered_json j = nlohmann::ordered_json::parse(line, nullptr, false);
  if (j.is_discarded()) return error("invalid_json", "the line is not valid JSON");
  if (!j.is_object()) return error("not_an_object", "a request is a JSON object such as {\"cmd\":\"pose\"}");
  nlohmann::ordered_json id = j.contains("id") ? j["id"] : nlohmann::ordered_json();
  if (!j.contains("cmd")) return error("bad_argument", "missing \"cmd\"", id);
  if (!j["cmd"].is_string()) return error("bad_argument", "\"cmd\" must be a string", id);
  const auto command = command_named(j["cmd"].get<std::string>());
  if (!command) return error("unknown_command", "unknown command '" + j["cmd"].get<std::string>() + "' (try 'help')", id);
  Request r;
  r.command = *command;
  r.id = id;
  for (auto it = j.begin(); it != j.end(); ++it) {
    const std::string& key = it.key();
    const nlohmann::ordered_json& v = it.value();
    if (key == "cmd" || key == "id") continue;
    if (key == "token") {
      if (!v.is_string()) return error("bad_argument", "\"token\" must be a string", id);
      r.token = v.get<std::string>();
    } else if (key == "scan" && r.command == Command::snapshot) {
      if (!v.is_string()) return error("bad_argument", "\"scan\" must be a string", id);
      if (v.get<std::string>().size() > 256) return error("bad_argument", "\"scan\" is longer than 256 bytes", id);
      r.label = v.get<std::string>();
    } else if (key == "since" && r.command == Command::snapshots) {
      if (!v.is_number_integer()) return error("bad_argument", "\"since\" must be an integer", id);
      r.since = v.get<std::int64_t>();
    } else if (key == "limit" && r.command == Command::snapshots) {
      if (!v.is_number_integer() || v.get<std::int64_t>() < 1 || v.get<std::int64_t>() > 5000) {
        return error("bad_argument", "\"limit\" must be an integer from 1 to 5000", id);
      }
      r.limit = v.get<std::int64_t>();
    } else if (key == "format" && r.command == Command::snapshots) {
      if (!v.is_string() || (v != "json" && v != "text")) {
        return error("bad_argument", "\"format\" must be \"json\" or \"text\"", id);
      }
      r.format = v.get<std::string>();
    } else if (key == "wait" && r.command == Command::snapshot) {
      if (!v.is_boolean()) return error("bad_argument", "\"wait\" must be true or false", id);
      r.wait = v.get<bool>();
    } else if ((key == "t_source" || key == "t_monotonic" || key == "t_wall") && r.command == Command::pose) {
      if (r.time_base) return error("bad_argument", "give one of \"t_source\", \"t_monotonic\", \"t_wall\"", id);
      // Seconds; within 1e9 s (2001 to 2033 for t_wall) nanoseconds fit and keep their precision.
      if (!v.is_number() || !std::isfinite(v.get<double>()) || std::abs(v.get<double>()) > 4e9)
        return error("bad_argument", "\"" + key + "\" must be a time in seconds", id);
      r.time_base = key;
      r.t_ns = static_cast<std::int64_t>(std::llround(v.get<double>() * 1e9));
    } else if ((key == "T_site_scanner" && r.command == Command::set_origin) ||
               (key == "T_scanner" && r.command == Command::correct)) {
      std::array<double, 16> m{};
      bool good = v.is_array() && v.size() == 4;
      for (std::size_t row = 0; good && row < 4; ++row) {
        good = v[row].is_array() && v[row].size() == 4;
        for (std::size_t col = 0; good && col < 4; ++col) {
          good = v[row][col].is_number() && std::isfinite(v[row][col].get<double>());
          if (good) m[4 * row + col] = v[row][col].get<double>();
        }
      }
      if (!good) return error("bad_argument", "\"" + key + "\" must be a 4x4 array of numbers (rows)", id);
      (r.command == Command::correct ? r.T_scanner : r.T_site_scanner) = m;
    } else if (key == "seq" && r.command == Command::correct) {
      if (!v.is_number_integer() || v.get<std::int64_t>() < 1)
        return error("bad_argument", "\"seq\" must be a snapshot's sequence number (1 or more)", id);
      r.seq = v.get<std::int64_t>();
    } else if (key == "enable" && r.command == Command::watch) {
      if (!v.is_boolean()) return error("bad_argument", "\"enable\" must be true or false", id);
      r.enable = v.get<bool>();
    } else if (key == "rate" && r.command == Command::watch) {
      if (!v.is_number()) return error("bad_argument", "\"rate\" must be a number", id);
      const double rate = v.get<double>();
      if (!(rate > 0.0 && rate <= 100.0)) return error("bad_argument", "\"rate\" must be above 0 and at most 100 (Hz)", id);
      r.rate_hz = rate;
    } else {
      return error("bad_argument", "unknown field \"" + key + "\" for " + to_string(r.command), id);
    }
  }
  if (r.command == Command::set_origin && !r.T_site_scanner)
    return error("bad_argument", "set_origin needs \"T_site_scanner\"", id);
  if (r.command == Command::correct && (!r.seq || !r.T_scanner))
    return error("bad_argument", "correct needs \"seq\" and \"T_scanner\"", id);
  return r;
}

nlohmann::ordered_json ok_reply(const std::string& cls, const nlohmann::ordered_json& id, nlohmann::ordered_json fields) {
  nlohmann::ordered_json j = {{"class", cls}, {"ok", true}};
  if (!id.is_null()) j["id"] = id;
  for (auto it = fields.begin(); it != fields.end(); ++it) j[it.key()] = it.value();
  return j;
}

nlohmann::ordered_json error_reply(const Error& e) {
  nlohmann::ordered_json detail = {{"code", e.code}, {"message", e.message}};
  for (auto it = e.details.begin(); it != e.details.end(); ++it) detail[it.key()] = it.value();
  nlohmann::ordered_json j = {{"class", "error"}, {"ok", false}, {"error", detail}};
  if (!e.id.is_null()) j["id"] = e.id;
  return j;
}

nlohmann::ordered_json banner(const std::string& version) {
  return {{"class", "version"}, {"ok", true}, {"release", version},
          {"protocol", {{"major", kProtocolMajor}, {"minor", kProtocolMinor}}}};
}

std::string to_line(const nlohmann::ordered_json& reply) {
  // Invalid UTF-8 from a label never reaches here (parse rejects it); replace
  // anyway rather than throw.
  return reply.dump(-1, ' ', false, nlohmann::ordered_json::error_handler_t::replace) + "\n";
}

std::vector<std::pair<std::string, std::string>> command_help() {
  return {{"pose", "current pose: frame, time stamps, state, T, T_scanner, position, quaternion, features, quality; "
                   "with \"t_source\", \"t_monotonic\" or \"t_wall\": the pose at that time"},
          {"snapshot", "store the scanner pose durably, once the rig is still (\"wait\": false: at once); "
                       "optional \"scan\" label (control)"},
          {"snapshots", "stored snapshots; optional \"since\": N, \"limit\": N (500), \"format\": \"json\" | \"text\""},
          {"reset", "the current pose becomes the new origin; clears the site origin (control)"},
          {"set_origin", "\"T_site_scanner\": 4x4: the current scanner pose is that pose of the site (control)"},
          {"correct", "\"seq\": N, \"T_scanner\": 4x4: snapshot N was really there (a registration's result); "
                      "the pose goes on from it (control)"},
          {"health", "cameras, sync, pipeline rate and latency, state, uptime, recent errors"},
          {"watch", "stream pose reports: \"enable\": true|false, \"rate\": Hz (default 10)"},
          {"view", "latest left image with the tracked features, JPEG in base64"},
          {"version", "protocol and release"},
          {"help", "this list"}};
}

}  // namespace vodom::proto
