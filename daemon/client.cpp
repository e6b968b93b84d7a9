// A small synchronous client over TCP or the Unix socket: one request, the
// reply printed readably or as JSON.
#include "daemon/client.h"

#include <utility>  // before Asio: Boost 1.74 with C++20 needs it

#include <algorithm>
#include <atomic>
#include <boost/asio.hpp>
#include <boost/program_options.hpp>
#include <chrono>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <Eigen/Geometry>
#include <cmath>
#include <nlohmann/json.hpp>
#include <optional>
#include <thread>

#include "core/metrics.h"
#include "proto/base64.h"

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
    if (tcp)
      asio::write(*tcp, asio::buffer(line));
    else
      asio::write(*local, asio::buffer(line));
  }
  json receive() {
    const std::size_t n = tcp ? asio::read_until(*tcp, buffer, '\n') : asio::read_until(*local, buffer, '\n');
    std::string line(asio::buffers_begin(buffer.data()),
                     asio::buffers_begin(buffer.data()) + static_cast<std::ptrdiff_t>(n));
    buffer.consume(n);
    return json::parse(line);
  }
};

std::string vec3(const json& v) {
  char text[96];
  std::snprintf(text, sizeof text, "%.4f %.4f %.4f", v[0].get<double>(), v[1].get<double>(),
                v[2].get<double>());
  return text;
}

void print_pose(const json& j) {
  if (j.contains("interpolated")) {
    const json& i = j["interpolated"];
    std::printf("between frames %lld and %lld (%.3f)  position %s m  epoch %lld\n", i["from"].value("frame", -1LL),
                i["to"].value("frame", -1LL), i.value("alpha", 0.0), vec3(j["position"]).c_str(), j.value("epoch", 0LL));
  } else {
    std::printf("frame %-7lld %-12s position %s m  quality %.2f  features %d  age %.0f ms  epoch %lld\n",
              j.value("frame", -1LL), j.value("state", "?").c_str(), vec3(j["position"]).c_str(),
              j.value("quality", 0.0), j.value("features", 0), j.value("age_ms", -1.0),
              j.value("epoch", 0LL));
  }
  if (j.contains("T_site")) {
    const json& T = j["T_site"];
    std::printf("  site position %.4f %.4f %.4f m\n", T[0][3].get<double>(), T[1][3].get<double>(),
                T[2][3].get<double>());
  }
  if (j.contains("reason")) std::printf("  (%s)\n", j.value("reason", "").c_str());
}

}  // namespace

// `vodom load`: N clients poll `pose` as fast as replies come for a while;
// prints round-trip latency percentiles and the daemon's frame rate then.
int load_command(const std::vector<std::string>& args) {
  std::string host = "127.0.0.1";
  int port = 7460, clients = 1;
  double seconds = 5, rate = 0;
  po::options_description o("vodom load options");
  o.add_options()("help,h", "this help")("host", po::value(&host), "vodomd host")(
      "port", po::value(&port), "port")("clients", po::value(&clients), "concurrent clients (default 1)")(
      "seconds", po::value(&seconds), "how long (default 5)")(
      "rate", po::value(&rate), "requests per second per client (default: each as fast as replies come)");
  po::variables_map vm;
  try {
    po::store(po::command_line_parser(args).options(o).run(), vm);
    if (vm.count("help")) {
      std::cout << o << "\n";
      return 0;
    }
    po::notify(vm);
  } catch (const po::error& e) {
    std::cerr << "vodom load: " << e.what() << "\n";
    return 2;
  }
  if (clients < 1 || clients > 1000 || !(seconds > 0 && seconds <= 600)) {
    std::cerr << "vodom load: --clients 1..1000, --seconds up to 600\n";
    return 2;
  }
  auto frames = [&]() -> std::pair<long long, double> {
    Connection c(host, port, "");
    c.receive();
    c.send({{"cmd", "health"}});
    const json h = c.receive();
    return {h["pipeline"]["frames_processed"].get<long long>(), h["pipeline"]["fps"].get<double>()};
  };
  try {
    const auto [frames_before, fps_before] = frames();
    std::vector<std::vector<double>> latencies(static_cast<std::size_t>(clients));
    std::vector<std::thread> threads;
    std::atomic<int> failures{0};
    const auto start = std::chrono::steady_clock::now();
    const auto end = start + std::chrono::duration<double>(seconds);
    for (int i = 0; i < clients; ++i) {
      threads.emplace_back([&, i] {
        try {
          Connection c(host, port, "");
          c.receive();
          auto next = std::chrono::steady_clock::now();
          while (std::chrono::steady_clock::now() < end) {
            if (rate > 0) {
              next += std::chrono::duration_cast<std::chrono::steady_clock::duration>(
                  std::chrono::duration<double>(1.0 / rate));
              std::this_thread::sleep_until(next);
            }
            const auto t0 = std::chrono::steady_clock::now();
            c.send({{"cmd", "pose"}});
            const json r = c.receive();
            const auto t1 = std::chrono::steady_clock::now();
            if (!r.value("ok", false)) ++failures;
            latencies[static_cast<std::size_t>(i)].push_back(
                std::chrono::duration<double, std::milli>(t1 - t0).count());
          }
        } catch (const std::exception&) {
          ++failures;
        }
      });
    }
    for (auto& t : threads) t.join();
    const double elapsed = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    const auto [frames_after, fps_after] = frames();
    std::vector<double> all;
    for (const auto& v : latencies) all.insert(all.end(), v.begin(), v.end());
    if (all.empty()) {
      std::cerr << "vodom load: no reply at all\n";
      return 1;
    }
    auto pct = [&](double q) { return percentile(all, q); };
    std::printf(
        "clients %d%s, %.1f s: %zu requests (%.0f per second), %d failures\n", clients,
        rate > 0 ? (" at " + std::to_string(static_cast<int>(rate)) + " Hz each").c_str() : " flat out",
        elapsed, all.size(), static_cast<double>(all.size()) / elapsed, failures.load());
    std::printf("pose round trip: p50 %.3f ms, p99 %.3f ms, max %.3f ms\n", pct(0.5), pct(0.99),
                *std::max_element(all.begin(), all.end()));
    std::printf("worker: %.1f frames/s during the load (reported fps %.1f before, %.1f after)\n",
                static_cast<double>(frames_after - frames_before) / elapsed, fps_before, fps_after);
    return failures > 0 ? 1 : 0;
  } catch (const std::exception& e) {
    std::cerr << "vodom load: " << e.what() << "\n";
    return 1;
  }
}

int client_command(const std::string& command, const std::vector<std::string>& args) {
  if (command == "load") return load_command(args);
  std::string host = "127.0.0.1", unix_path, token, out, label, clock_name = "wall";
  int port = 7460;
  bool as_json = false, text = false, now = false;
  std::optional<double> at;
  std::vector<double> site;
  long long since = 0;
  double rate = 10;
  po::options_description o("vodom " + command + " options");
  o.add_options()("help,h", "this help")("host", po::value(&host), "vodomd host (default 127.0.0.1)")(
      "port", po::value(&port), "vodomd port (default 7460)")("unix", po::value(&unix_path),
                                                              "use this Unix socket")(
      "json", po::bool_switch(&as_json), "print the replies as JSON lines")("token", po::value(&token),
                                                                            "token for snapshot/reset");
  if (command == "snapshot") {
    o.add_options()("label", po::value(&label), "scan label")(
        "now", po::bool_switch(&now), "store the current pose at once instead of waiting for the rig to stand still");
  }
  if (command == "pose") {
    o.add_options()("at", po::value<double>()->notifier([&](double t) { at = t; }),
                    "the pose at this time (seconds) instead of the latest")(
        "clock", po::value(&clock_name), "the clock of --at: wall (Unix time, default), monotonic or source");
  }
  if (command == "set-origin") {
    o.add_options()("pose", po::value(&site)->multitoken(),
                    "the scanner's site pose now: X Y Z [YAW_DEG] (metres, degrees about the site's vertical z), "
                    "or 16 numbers, the 4x4 matrix row by row");
  }
  if (command == "snapshots") {
    o.add_options()("since", po::value(&since), "only snapshots after this sequence number")(
        "text", po::bool_switch(&text), "ScannerPose.txt format");
  }
  if (command == "watch") o.add_options()("rate", po::value(&rate), "reports per second (default 10)");
  if (command == "view") o.add_options()("out", po::value(&out)->required(), "JPEG file to write");
  po::positional_options_description positional;
  if (command == "snapshot") positional.add("label", 1);
  if (command == "set-origin") positional.add("pose", -1);
  po::variables_map vm;
  try {
    po::store(po::command_line_parser(args).options(o).positional(positional).run(), vm);
    if (vm.count("help")) {
      std::cout << o << "\n";
      return 0;
    }
    po::notify(vm);
    if (command == "set-origin" && site.size() != 3 && site.size() != 4 && site.size() != 16)
      throw po::error("give X Y Z, X Y Z YAW_DEG, or the 16 numbers of a 4x4 matrix");
    if (clock_name != "wall" && clock_name != "monotonic" && clock_name != "source")
      throw po::error("--clock is wall, monotonic or source");
    if (command == "set-origin" && site.size() != 3 && site.size() != 4 && site.size() != 16)
      throw po::error("give X Y Z, X Y Z YAW_DEG, or the 16 numbers of a 4x4 matrix");
    if (clock_name != "wall" && clock_name != "monotonic" && clock_name != "source")
      throw po::error("--clock is wall, monotonic or source");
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
    json request = {{"cmd", command == "set-origin" ? "set_origin" : command}, {"id", 1}};
    if (!token.empty()) request["token"] = token;
    if (command == "snapshot" && !label.empty()) request["scan"] = label;
    if (command == "snapshot" && now) request["wait"] = false;
    if (command == "pose" && at) request["t_" + clock_name] = *at;
    if (command == "set-origin") {
      Eigen::Matrix4d T = Eigen::Matrix4d::Identity();
      if (site.size() == 16) {
        for (int i = 0; i < 16; ++i) T(i / 4, i % 4) = site[static_cast<std::size_t>(i)];
      } else {
        const double yaw = site.size() == 4 ? site[3] * M_PI / 180.0 : 0.0;
        T.block<3, 3>(0, 0) = Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitZ()).toRotationMatrix();
        T.block<3, 1>(0, 3) = Eigen::Vector3d(site[0], site[1], site[2]);
      }
      json rows = json::array();
      for (int r = 0; r < 4; ++r) rows.push_back({T(r, 0), T(r, 1), T(r, 2), T(r, 3)});
      request["T_site_scanner"] = rows;
    }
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
        std::cerr << "vodom " << command << ": " << e.value("message", "failed") << " ("
                  << e.value("code", "?") << ")\n";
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
        std::printf("snapshot %lld stored (scan '%s', epoch %lld, frame %lld)\n",
                    reply["seq"].get<long long>(), reply.value("scan", "").c_str(),
                    reply["epoch"].get<long long>(), reply["frame"].get<long long>());
        if (reply.contains("still")) {
          const json& still = reply["still"];
          std::printf("  the mean of %d still frames (spread %.1f mm, %.2f deg), after waiting %.2f s\n",
                      still.value("frames", 0), still.value("spread_mm", 0.0), still.value("spread_deg", 0.0),
                      still.value("waited_s", 0.0));
        }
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
            std::printf("%5lld  epoch %-3lld %-16s position %.4f %.4f %.4f m", s["seq"].get<long long>(),
                        s["epoch"].get<long long>(), s["scan"].get<std::string>().c_str(),
                        T[0][3].get<double>(), T[1][3].get<double>(), T[2][3].get<double>());
            if (s.contains("corrected")) {
              const auto& C = s["corrected"]["T_scanner"];
              std::printf("; corrected %.4f %.4f %.4f m", C[0][3].get<double>(), C[1][3].get<double>(),
                          C[2][3].get<double>());
            }
            std::printf("\n");
          }
        }
        if (reply.value("more", false)) {
          c.send(request);
          continue;
        }
      } else if (cls == "set_origin") {
        std::printf("site origin set at frame %lld (epoch %lld): poses and snapshots now carry T_site\n",
                    reply["frame"].get<long long>(), reply["epoch"].get<long long>());
      } else if (cls == "reset") {
        std::printf("origin reset; epoch %lld\n", reply["epoch"].get<long long>());
      } else if (cls == "view") {
        const auto bytes = proto::base64_decode(reply["data"].get<std::string>());
        if (!bytes) throw std::runtime_error("the reply's image is not valid base64");
        std::ofstream f(out, std::ios::binary);
        f.write(reinterpret_cast<const char*>(bytes->data()), static_cast<std::streamsize>(bytes->size()));
        if (!f) throw std::runtime_error(out + ": cannot write");
        std::printf("frame %lld, %dx%d, %zu features: written to %s\n", reply["frame"].get<long long>(),
                    reply["width"].get<int>(), reply["height"].get<int>(),
                    reply["features"].get<std::size_t>(), out.c_str());
      } else {
        std::cout << reply.dump(2) << "\n";
      }
      return 0;
    }
  } catch (const std::exception& e) {
    std::cerr << "vodom " << command << ": cannot talk to vodomd at "
              << (unix_path.empty() ? host + ":" + std::to_string(port) : unix_path) << ": " << e.what()
              << "\n";
    return 1;
  }
}

}  // namespace vodom
