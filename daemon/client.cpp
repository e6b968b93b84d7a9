// A small synchronous client over TCP or the Unix socket: one request, the
// reply printed readably or as JSON.
#include "daemon/client.h"

#include <utility>  // before Asio: Boost 1.74 with C++20 needs it
#include <boost/asio.hpp>
#include <boost/program_options.hpp>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <iostream>
#include <nlohmann/json.hpp>

namespace vodom {
namespace asio = boost::asio;
namespace po = boost::program_options;
using json = nlohmann::ordered_json;

namespace {

struct Connection {
  asio::io_context io;
  std::unique_ptr<asio::ip::tcp::socket> tcp;
  std::unique_ptr<asio::local::stream_protocol::socket> local;
  asio::streambuf buffer;

  Connection(const std::string& host, int port, const std::string& unix_path) {
    if (!unix_path.empty()) {
      local = std::make_unique<asio::local::stream_protocol::socket>(io);
      local->connect(asio::local::stream_protocol::endpoint(unix_path));
    } else {
      tcp = std::make_unique<asio::ip::tcp::socket>(io);
      asio::ip::tcp::resolver resolver(io);
      asio::connect(*tcp, resolver.resolve(host, std::to_string(port)));
    }
  }
  void send(const json& request) {
    const std::string line = request.dump() + "\n";
    if (tcp) asio::write(*tcp, asio::buffer(line));
    else asio::write(*local, asio::buffer(line));
  }
  json receive() {
    const std::size_t n = tcp ? asio::read_until(*tcp, buffer, '\n') : asio::read_until(*local, buffer, '\n');
    std::string line(asio::buffers_begin(buffer.data()), asio::buffers_begin(buffer.data()) + static_cast<std::ptrdiff_t>(n));
    buffer.consume(n);
    return json::parse(line);
  }
};

std::string vec3(const json& v) {
  char text[96];
  std::snprintf(text, sizeof text, "%.4f %.4f %.4f", v[0].get<double>(), v[1].get<double>(), v[2].get<double>());
  return text;
}

void print_pose(const json& j) {
  std::printf("frame %-7lld %-12s position %s m  quality %.2f  features %d  age %.0f ms  epoch %lld\n",
              j.value("frame", -1LL), j.value("state", "?").c_str(), vec3(j["position"]).c_str(),
              j.value("quality", 0.0), j.value("features", 0), j.value("age_ms", -1.0), j.value("epoch", 0LL));
}

}  // namespace

bool is_client_command(const std::string& c) {
  return c == "pose" || c == "watch" || c == "snapshot" || c == "snapshots" || c == "reset" || c == "health" ||
         c == "view";
}

int client_command(const std::string& command, const std::vector<std::string>& args) {
  std::string host = "127.0.0.1", unix_path, token, out, label;
  int port = 7460;
  bool as_json = false, text = false;
  long long since = 0;
  double rate = 10;
  po::options_description o("vodom " + command + " options");
  o.add_options()("help,h", "this help")("host", po::value(&host), "vodomd host (default 127.0.0.1)")
      ("port", po::value(&port), "vodomd port (default 7460)")("unix", po::value(&unix_path), "use this Unix socket")
      ("json", po::bool_switch(&as_json), "print the replies as JSON lines")
      ("token", po::value(&token), "token for snapshot/reset");
  if (command == "snapshot") o.add_options()("label", po::value(&label), "scan label");
  if (command == "snapshots") {
    o.add_options()("since", po::value(&since), "only snapshots after this sequence number")
        ("text", po::bool_switch(&text), "ScannerPose.txt format");
  }
  if (command == "watch") o.add_options()("rate", po::value(&rate), "reports per second (default 10)");
  if (command == "view") o.add_options()("out", po::value(&out)->required(), "JPEG file to write");
  po::positional_options_description positional;
  if (command == "snapshot") positional.add("label", 1);
  po::variables_map vm;
  try {
    po::store(po::command_line_parser(args).options(o).positional(positional).run(), vm);
    if (vm.count("help")) {
      std::cout << o << "\n";
      return 0;
    }
    po::notify(vm);
  } catch (const po::error& e) {
    std::cerr << "vodom " << command << ": " << e.what() << "\n" << o << "\n";
    return 2;
  }

  try {
    Connection c(host, port, unix_path);
    const json banner = c.receive();
    if (!banner.value("ok", false)) {
      std::cerr << "vodom " << command << ": " << banner["error"].value("message", "refused") << "\n";
      return 1;
    }
    json request = {{"cmd", command}, {"id", 1}};
    if (!token.empty()) request["token"] = token;
    if (command == "snapshot" && !label.empty()) request["scan"] = label;
    if (command == "snapshots") {
      if (since > 0) request["since"] = since;
      if (text) request["format"] = "text";
    }
    if (command == "watch") request = {{"cmd", "watch"}, {"id", 1}, {"enable", true}, {"rate", rate}};
    c.send(request);
    for (;;) {
      const json reply = c.receive();
      if (as_json) std::cout << reply.dump() << std::endl;
      if (!reply.value("ok", false)) {
        const json e = reply.value("error", json::object());
        std::cerr << "vodom " << command << ": " << e.value("message", "failed") << " (" << e.value("code", "?") << ")\n";
        return 1;
      }
      const std::string cls = reply.value("class", "");
      if (command == "watch") {
        if (cls == "pose" && !as_json) print_pose(reply);
        continue;
      }
      if (as_json) return 0;
      if (cls == "pose") {
        print_pose(reply);
      } else if (cls == "snapshot") {
        std::printf("snapshot %lld stored (scan '%s', epoch %lld, frame %lld)\n", reply["seq"].get<long long>(),
                    reply.value("scan", "").c_str(), reply["epoch"].get<long long>(), reply["frame"].get<long long>());
      } else if (cls == "snapshots") {
        if (reply.value("more", false)) {
          // Print this page, then ask for the next.
          request["since"] = reply["last_seq"];
        }
        if (reply.contains("text")) {
          std::cout << reply["text"].get<std::string>();
        } else {
          for (const auto& s : reply["snapshots"]) {
            const auto& T = s["T_scanner"];
            std::printf("%5lld  epoch %-3lld %-16s position %.4f %.4f %.4f m\n", s["seq"].get<long long>(),
                        s["epoch"].get<long long>(), s["scan"].get<std::string>().c_str(), T[0][3].get<double>(),
                        T[1][3].get<double>(), T[2][3].get<double>());
          }
        }
        if (reply.value("more", false)) {
          c.send(request);
          continue;
        }
      } else if (cls == "reset") {
        std::printf("origin reset; epoch %lld\n", reply["epoch"].get<long long>());
      } else if (cls == "view") {
        // Decode base64 and write the JPEG.
        const std::string data = reply["data"].get<std::string>();
        std::string bytes;
        int val = 0, bits = -8;
        for (unsigned char ch : data) {
          const char* table = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
          const char* p = std::strchr(table, ch);
          if (ch == '=' || !p || !ch) break;
          val = (val << 6) + static_cast<int>(p - table);
          bits += 6;
          if (bits >= 0) {
            bytes.push_back(static_cast<char>((val >> bits) & 0xFF));
            bits -= 8;
          }
        }
        std::ofstream f(out, std::ios::binary);
        f << bytes;
        if (!f) throw std::runtime_error(out + ": cannot write");
        std::printf("frame %lld, %dx%d, %zu features: written to %s\n", reply["frame"].get<long long>(),
                    reply["width"].get<int>(), reply["height"].get<int>(), reply["features"].get<std::size_t>(),
                    out.c_str());
      } else {
        std::cout << reply.dump(2) << "\n";
      }
      return 0;
    }
  } catch (const std::exception& e) {
    std::cerr << "vodom " << command << ": cannot talk to vodomd at "
              << (unix_path.empty() ? host + ":" + std::to_string(port) : unix_path) << ": " << e.what() << "\n";
    return 1;
  }
}

}  // namespace vodom
