// vodom-soak: vodomd for minutes or hours, as it ships (daemon/vodomd.h),
// on the fake V4L2 kernel's cameras (tests/support/fake_v4l2.h), with clients
// that connect, ask, watch, take snapshots and vanish at random, and a camera
// that drops out and comes back. Reports the daemon's resident memory, open
// descriptors, threads, journal size, frame rate and request latency every
// interval, and judges them after a warm-up: no growth. Before that, it
// measures what the box spends at the cameras' real rate: 1280x1024 GREY
// pairs at 60 Hz, paced on the monotonic clock, no decoding: CPU time per
// second of frames and camera-to-pose latency. docs/product.md, "A daemon
// that runs for weeks"; scripts/soak runs it.
//
// vodom-soak [--minutes M | --hours H] [--report-s S] [--warmup-s S]
//            [--size WxH] [--soak-fps HZ] [--measure-s S] [--measure-size WxH]
//            [--clients N] [--dropout-s S] [--threads N] [--out DIR]
// Exit status 0 when every judgement holds, 1 when one does not.
#include <sys/prctl.h>
#include <unistd.h>

#include <algorithm>
#include <csignal>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <map>
#include <mutex>
#include <optional>
#include <nlohmann/json.hpp>
#include <random>
#include <set>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include <linux/videodev2.h>

#include "core/calibration.h"
#include "core/metrics.h"
#include "daemon/vodomd.h"
#include "drivers/recorded.h"
#include "drivers/source_spec.h"
#include "drivers/synthetic.h"
#include "tests/daemon/daemon_harness.h"
#include "tests/support/fake_v4l2.h"

namespace fs = std::filesystem;
using nlohmann::json;
using Clock = std::chrono::steady_clock;

namespace vodom {
namespace {

double seconds_since(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }

// ---------------------------------------------------------------- the daemon

// The child: the fake kernel with two cameras serving the rendered walk back
// and forth, one of them pulled out for a few seconds every `dropout_s`, and
// vodomd_main on it. Its own options start with --soak-; the rest are vodomd's.
int daemon_child(int argc, char** argv) {
  ::prctl(PR_SET_PDEATHSIG, SIGTERM);  // the driver gone (interrupted), the daemon stops too
  std::string frames_dir;
  double fps = 60, dropout_s = 0;
  bool paced = true;
  std::vector<char*> rest = {argv[0]};
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto value = [&] { return i + 1 < argc ? std::string(argv[++i]) : std::string(); };
    if (a == "--soak-child") continue;
    if (a == "--soak-frames") {
      frames_dir = value();
    } else if (a == "--soak-fps") {
      fps = std::stod(value());
    } else if (a == "--soak-dropout-s") {
      dropout_s = std::stod(value());
    } else if (a == "--soak-unpaced") {
      paced = false;
    } else {
      rest.push_back(argv[i]);
    }
  }
  std::vector<cv::Mat> left, right;
  auto source = open_sequence(frames_dir);
  while (auto f = source->next()) {
    left.push_back(f->left);
    right.push_back(f->right);
  }
  if (left.size() < 2) {
    std::fprintf(stderr, "vodom-soak: no frames in %s\n", frames_dir.c_str());
    return 1;
  }
  // Forth and back, so that the walk has no jump where it starts over.
  const auto n = static_cast<std::int64_t>(left.size());
  auto frame_of = [n](std::int64_t seq) {
    const std::int64_t k = seq % (2 * n - 2);
    return static_cast<std::size_t>(k < n ? k : 2 * n - 2 - k);
  };
  test::FakeV4l2 fake;
  fake.set_paced(paced);
  auto spec = [&](const std::string& serial, const std::vector<cv::Mat>& images) {
    test::FakeCameraSpec s;
    s.serial = serial;
    s.formats = {{V4L2_PIX_FMT_GREY, {images.front().size()}, {fps}}};
    s.image = [&images, frame_of](std::int64_t seq) { return images[frame_of(seq)]; };
    return s;
  };
  fake.plug("/dev/video0", spec("SOAKL", left));
  fake.plug("/dev/video1", spec("SOAKR", right));
  std::atomic<bool> done{false};
  std::thread dropouts([&] {
    if (dropout_s <= 0) return;
    auto next = Clock::now() + std::chrono::duration<double>(dropout_s);
    while (!done) {
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
      if (Clock::now() < next) continue;
      fake.unplug("/dev/video1");  // the cable pulled out ...
      for (int i = 0; i < 30 && !done; ++i) std::this_thread::sleep_for(std::chrono::milliseconds(100));
      fake.plug("/dev/video1", spec("SOAKR", right));  // ... and back in, three seconds later
      next = Clock::now() + std::chrono::duration<double>(dropout_s);
    }
  });
  const int code = vodomd_main(static_cast<int>(rest.size()), rest.data(), {&fake, &fake});
  done = true;
  dropouts.join();
  return code;
}

// ------------------------------------------------------------------ the box

struct ProcessSample {
  double rss_mb = 0;
  int descriptors = 0, sockets = 0, threads = 0;  // descriptors: files and devices, not sockets
  double cpu_s = 0;     // user + system since it started
  double system_s = 0;  // of which in the kernel
};

ProcessSample sample_process(pid_t pid) {
  ProcessSample s;
  const std::string proc = "/proc/" + std::to_string(pid);
  std::ifstream status(proc + "/status");
  for (std::string line; std::getline(status, line);) {
    if (line.rfind("VmRSS:", 0) == 0) s.rss_mb = std::stod(line.substr(6)) / 1024.0;
    if (line.rfind("Threads:", 0) == 0) s.threads = std::stoi(line.substr(8));
  }
  std::error_code ec;
  for (auto it = fs::directory_iterator(proc + "/fd", ec); !ec && it != fs::directory_iterator(); it.increment(ec)) {
    std::error_code link_error;
    const std::string target = fs::read_symlink(it->path(), link_error).string();
    // The clients' connections come and go with them: counted apart.
    ++(target.rfind("socket:", 0) == 0 ? s.sockets : s.descriptors);
  }
  std::ifstream stat(proc + "/stat");
  std::string text((std::istreambuf_iterator<char>(stat)), std::istreambuf_iterator<char>());
  const auto close = text.rfind(')');
  if (close != std::string::npos) {
    std::istringstream fields(text.substr(close + 2));
    std::vector<std::string> f((std::istream_iterator<std::string>(fields)), std::istream_iterator<std::string>());
    // Fields 14 and 15 of /proc/PID/stat (utime, stime), counted from the state (field 3).
    if (f.size() > 12) {
      const double tick = static_cast<double>(::sysconf(_SC_CLK_TCK));
      s.system_s = std::stod(f[12]) / tick;
      s.cpu_s = std::stod(f[11]) / tick + s.system_s;
    }
  }
  return s;
}

// The process as it settles: vodomd opens files for a moment (the held
// pose is replaced each second: its temporary file and the directory's
// descriptor), so the descriptors are the fewest of a few looks a tenth of a
// second apart. A leak stays in every look.
ProcessSample settled_sample(pid_t pid) {
  ProcessSample s = sample_process(pid);
  for (int look = 0; look < 4; ++look) {
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
    const ProcessSample again = sample_process(pid);
    s.descriptors = std::min(s.descriptors, again.descriptors);
    s.threads = std::min(s.threads, again.threads);
  }
  return s;
}

json health_of(int port) {
  try {
    test::LineClient c(port);
    c.read_json(5);
    return c.request(R"({"cmd":"health"})", 5);
  } catch (const std::exception&) {
    return json();
  }
}

// ------------------------------------------------------------- the clients

struct Traffic {
  std::mutex mutex;
  std::vector<double> latency_ms;  // pose round trips since the last report
  std::set<std::int64_t> acknowledged;
  long requests = 0, refusals = 0, failures = 0, vanished = 0;
  std::vector<std::string> problems;
};

// One client at a time per thread, each doing something a real one does, then
// going away (often rudely).
void client_loop(int port, unsigned seed, const std::atomic<bool>& stop, Traffic& traffic) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(0, 1);
  int snapshot_label = 0;
  while (!stop) {
    const double pick = u(rng);
    try {
      test::LineClient c(port);
      if (c.read_json(5).value("class", "") != "version") throw std::runtime_error("no version banner");
      if (pick < 0.40) {  // the scanner software asking where it is, a few times
        const int n = 1 + static_cast<int>(u(rng) * 20);
        for (int i = 0; i < n && !stop; ++i) {
          const auto t0 = Clock::now();
          const json r = c.request(R"({"cmd":"pose"})", 5);
          const double ms = 1e3 * seconds_since(t0);
          std::lock_guard lock(traffic.mutex);
          ++traffic.requests;
          if (r.value("class", "") != "pose") ++traffic.failures;
          traffic.latency_ms.push_back(ms);
        }
      } else if (pick < 0.55) {  // a tablet watching, then its Wi-Fi gone
        const json r = c.request(R"({"cmd":"watch","enable":true,"rate":20})", 5);
        const auto until = Clock::now() + std::chrono::milliseconds(200 + static_cast<int>(u(rng) * 2000));
        while (Clock::now() < until && !stop) c.read_line(0.5);
        std::lock_guard lock(traffic.mutex);
        ++traffic.requests;
        ++traffic.vanished;
        if (!r.value("ok", false)) {
          ++traffic.failures;
          traffic.problems.push_back("watch: " + r.dump());
        }
      } else if (pick < 0.56) {  // a snapshot, acknowledged or refused
        const json r = c.request(R"({"cmd":"snapshot","wait":false,"scan":"soak )" + std::to_string(seed) + "-" +
                                     std::to_string(++snapshot_label) + "\"}",
                                 10);
        std::lock_guard lock(traffic.mutex);
        ++traffic.requests;
        if (r.value("ok", false)) {
          traffic.acknowledged.insert(r.value("seq", std::int64_t{-1}));
        } else {
          const std::string code = r.contains("error") ? r["error"].value("code", "") : "";
          if (code == "not_tracking" || code == "rate_limited") {
            ++traffic.refusals;  // a camera out, or too many at once: the daemon says so
          } else {
            ++traffic.failures;
            traffic.problems.push_back("snapshot: " + r.dump());
          }
        }
      } else if (pick < 0.72) {
        const json r = c.request(R"({"cmd":"health"})", 5);
        std::lock_guard lock(traffic.mutex);
        ++traffic.requests;
        if (r.value("class", "") != "health") ++traffic.failures;
      } else if (pick < 0.80) {  // half a request, then gone
        c.send_raw(R"({"cmd":"po)");
        std::lock_guard lock(traffic.mutex);
        ++traffic.vanished;
      } else if (pick < 0.86) {  // garbage
        c.send_raw("\x01\xff{not json\n");
        const json r = c.read_json(5);
        std::lock_guard lock(traffic.mutex);
        ++traffic.requests;
        if (!r.contains("error") || r["error"].value("code", "") != "invalid_json") {
          ++traffic.failures;
          traffic.problems.push_back("garbage answered with: " + r.dump());
        }
      } else if (pick < 0.90) {  // a view of the image, not read to the end
        c.send_raw("{\"cmd\":\"view\"}\n");
        std::lock_guard lock(traffic.mutex);
        ++traffic.vanished;
      } else {  // connected, silent, gone
        std::this_thread::sleep_for(std::chrono::milliseconds(static_cast<int>(u(rng) * 500)));
      }
    } catch (const std::exception& e) {
      std::lock_guard lock(traffic.mutex);
      ++traffic.failures;
      if (traffic.problems.size() < 20) traffic.problems.push_back(e.what());
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(20 + static_cast<int>(u(rng) * 300)));
  }
}

// ------------------------------------------------------------------ driver

struct Options {
  double duration_s = 600, report_s = 60, warmup_s = 120;
  cv::Size size{640, 512}, measure_size{1280, 1024};
  double soak_fps = 120, measure_s = 60, dropout_s = 45;
  int clients = 4;
  int threads = 0;  // vodomd's `threads`
  std::string out;
};

cv::Size parse_size(const std::string& text) {
  const std::optional<cv::Size> size = parse_image_size(text);
  if (!size) throw std::invalid_argument("expected WIDTHxHEIGHT, got '" + text + "'");
  return *size;
}

Options parse(int argc, char** argv) {
  Options o;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (i + 1 >= argc) throw std::invalid_argument("option " + a + " needs a value");
    const std::string v = argv[++i];
    if (a == "--minutes") o.duration_s = 60 * std::stod(v);
    else if (a == "--hours") o.duration_s = 3600 * std::stod(v);
    else if (a == "--report-s") o.report_s = std::stod(v);
    else if (a == "--warmup-s") o.warmup_s = std::stod(v);
    else if (a == "--size") o.size = parse_size(v);
    else if (a == "--measure-size") o.measure_size = parse_size(v);
    else if (a == "--soak-fps") o.soak_fps = std::stod(v);
    else if (a == "--measure-s") o.measure_s = std::stod(v);
    else if (a == "--dropout-s") o.dropout_s = std::stod(v);
    else if (a == "--clients") o.clients = std::stoi(v);
    else if (a == "--threads") o.threads = std::stoi(v);
    else if (a == "--out") o.out = v;
    else throw std::invalid_argument("unknown option " + a);
  }
  return o;
}

// The rendered walk the cameras serve: the first 80 frames of `stations`.
std::string render_frames(const fs::path& dir, cv::Size size) {
  const fs::path out = dir / ("frames-" + std::to_string(size.width) + "x" + std::to_string(size.height));
  if (fs::exists(out / "stereoCalibration.yml")) return out.string();
  synth::SynthOptions o;
  o.scenario = "stations";
  o.rig.size = size;
  o.seed = 3;
  synth::SyntheticSource source(o);
  synth::write_sequence(source, out.string(), {}, 80);
  return out.string();
}

std::vector<std::string> daemon_args(const std::string& frames, double fps, double dropout_s) {
  return {"--soak-child", "--soak-frames", frames, "--soak-fps", std::to_string(fps),
          "--soak-dropout-s", std::to_string(dropout_s), "--source", "v4l2",
          "--set", "calibration=" + frames + "/stereoCalibration.yml", "--set", "left_camera=SOAKL",
          "--set", "right_camera=SOAKR", "--set", "camera_fps=" + std::to_string(fps),
          "--set", "idle_timeout_s=30",
          // The pose history holds `history_s` of frames, 1.2 kB each: its
          // memory follows the frame rate the machine reaches, and on a
          // loaded one that swings from about 10 fps to the cameras' 120 Hz
          // between two rows — a minute of it from 0.7 to 8.6 MB, beyond
          // the 5 MB the judgement allows. Ten seconds are full within the
          // warm-up and swing by 1.4 MB at most (at the default 600 s it
          // would grow for ten minutes).
          "--set", "history_s=10"};
}

std::vector<std::string> with_size(std::vector<std::string> args, cv::Size size, int threads) {
  args.insert(args.end(), {"--set", "camera_size=" + std::to_string(size.width) + "x" + std::to_string(size.height),
                           "--set", "threads=" + std::to_string(threads)});
  return args;
}

// What the box spends at the cameras' rate: no clients, no dropouts.
void measure(const Options& o, const fs::path& work, std::FILE* report) {
  const std::string frames = render_frames(work, o.measure_size);
  test::Daemon d((work / "measure").string(), with_size(daemon_args(frames, 60, 0), o.measure_size, o.threads), 0,
                 "vodom-soak");
  if (!d.ready()) throw std::runtime_error("the measuring vodomd did not start:\n" + d.log_text());
  // Counted from the first second of tracking on (the first keyframes, the caches).
  json h0 = health_of(d.port());
  for (const auto until = Clock::now() + std::chrono::seconds(30); !h0.is_object() || h0.value("state", "") != "tracking";) {
    if (Clock::now() > until) throw std::runtime_error("the measuring vodomd is not tracking: " + h0.dump());
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
    h0 = health_of(d.port());
  }
  std::this_thread::sleep_for(std::chrono::seconds(1));
  h0 = health_of(d.port());
  const ProcessSample p0 = sample_process(d.pid());
  const auto t0 = Clock::now();
  // vodomd's latency figures cover its last 256 frames (4.3 s at 60 Hz): one
  // such window every 4 s, so that the whole measurement is seen.
  std::vector<double> window_p99;
  const auto until = t0 + std::chrono::duration<double>(o.measure_s);
  for (auto next = t0 + std::chrono::seconds(4); next < until; next += std::chrono::seconds(4)) {
    std::this_thread::sleep_until(next);
    const json h = health_of(d.port());
    if (h.is_object() && h.contains("pipeline")) window_p99.push_back(h["pipeline"]["latency_ms"].value("p99", 0.0));
  }
  std::this_thread::sleep_until(until);
  const json h1 = health_of(d.port());
  if (h1.is_object() && h1.contains("pipeline")) window_p99.push_back(h1["pipeline"]["latency_ms"].value("p99", 0.0));
  std::sort(window_p99.begin(), window_p99.end());
  const ProcessSample p1 = sample_process(d.pid());
  if (!h1.is_object() || !h1.contains("pipeline")) throw std::runtime_error("the measuring vodomd gave no health");
  const double wall = seconds_since(t0);
  const auto processed = [](const json& h) { return h["pipeline"].value("frames_processed", std::int64_t{0}); };
  const double frames_done = static_cast<double>(processed(h1) - processed(h0));
  const double cpu = p1.cpu_s - p0.cpu_s;
  std::fprintf(report,
               "measure: %dx%d GREY pairs at 60 Hz for %.0f s, threads %d: %.0f frames processed (%.1f fps), vodomd CPU %.3f "
               "core-seconds per second of frames (%.3f of one core over the wall time, %.0f %% of it in the kernel), "
               "camera-to-pose latency p50 %.1f ms, p99 %.1f ms (of the last 256 frames; over %zu windows of 256 "
               "frames, one every 4 s: median %.1f ms, largest %.1f ms), state %s\n",
               o.measure_size.width, o.measure_size.height, wall, o.threads, frames_done, frames_done / wall,
               frames_done > 0 ? cpu / (frames_done / 60.0) : 0.0, cpu / wall,
               cpu > 0 ? 100.0 * (p1.system_s - p0.system_s) / cpu : 0.0,
               h1["pipeline"]["latency_ms"].value("p50", 0.0), h1["pipeline"]["latency_ms"].value("p99", 0.0),
               window_p99.size(), window_p99.empty() ? 0.0 : window_p99[(window_p99.size() - 1) / 2],
               window_p99.empty() ? 0.0 : window_p99.back(), h1.value("state", "?").c_str());
  std::fflush(report);
  if (d.stop() != 0) throw std::runtime_error("the measuring vodomd did not stop cleanly:\n" + d.log_text());
}

struct Row {
  double t_s;
  ProcessSample p;
  double journal_kb, fps, p50_ms, p99_ms;
  double map_mb;  // the odometer's map of keyframes (health's map), bounded by its capacity
  int map_keyframes, map_capacity;
  bool cameras_ok;
};

int soak(const Options& o, const fs::path& work, std::FILE* report) {
  const std::string frames = render_frames(work, o.size);
  const fs::path state = work / "soak";
  test::Daemon d(state.string(), with_size(daemon_args(frames, o.soak_fps, o.dropout_s), o.size, o.threads), 0,
                 "vodom-soak");
  if (!d.ready()) throw std::runtime_error("the soaking vodomd did not start:\n" + d.log_text());
  std::fprintf(report,
               "soak: %dx%d pairs at %.0f Hz (faster than the cameras' real rate), %d clients at random, the right "
               "camera out for 3 s every %.0f s; a row every %.0f s, judged after %.0f s of warm-up\n",
               o.size.width, o.size.height, o.soak_fps, o.clients, o.dropout_s, o.report_s, o.warmup_s);
  std::fprintf(report, "%8s %8s %5s %7s %7s %10s %7s %8s %8s %8s %7s %6s %s\n", "t_s", "rss_mb", "fds", "sockets",
               "threads", "journal_kb", "fps", "req_p50", "req_p99", "requests", "map_kf", "map_mb", "cameras");
  std::fflush(report);
  const ProcessSample before_clients = sample_process(d.pid());
  Traffic traffic;
  std::atomic<bool> stop{false};
  std::vector<std::thread> clients;
  for (int i = 0; i < o.clients; ++i)
    clients.emplace_back(client_loop, d.port(), 1000u + static_cast<unsigned>(i), std::cref(stop), std::ref(traffic));

  std::vector<Row> rows;
  const auto t0 = Clock::now();
  for (int k = 1; seconds_since(t0) < o.duration_s; ++k) {
    const auto due = t0 + std::chrono::duration<double>(std::min(k * o.report_s, o.duration_s));
    std::this_thread::sleep_until(due);
    if (!d.running()) break;
    // Descriptors and threads are compared with both cameras in: wait out a dropout.
    json h;
    bool cameras_in = false;
    for (int tries = 0; tries < 60 && !cameras_in; ++tries) {
      if (tries > 0) std::this_thread::sleep_for(std::chrono::milliseconds(250));
      h = health_of(d.port());
      cameras_in = h.contains("cameras") && !h["cameras"].empty();
      if (cameras_in)
        for (const json& c : h["cameras"]) cameras_in = cameras_in && c.value("state", "") == "streaming";
    }
    Row r{};
    r.cameras_ok = cameras_in;
    r.t_s = seconds_since(t0);
    r.p = settled_sample(d.pid());
    std::error_code ec;
    const std::string journal = h.contains("journal") ? h["journal"].value("path", std::string()) : std::string();
    r.journal_kb = static_cast<double>(fs::file_size(journal, ec)) / 1024.0;
    if (ec) r.journal_kb = 0;
    r.fps = h.contains("pipeline") ? h["pipeline"].value("fps", 0.0) : 0.0;
    const json map = h.value("map", json::object());
    r.map_keyframes = map.value("keyframes", 0);
    r.map_capacity = map.value("capacity", 0);
    r.map_mb = map.value("mb", 0.0);
    std::vector<double> latency;
    long requests = 0;
    {
      std::lock_guard lock(traffic.mutex);
      latency.swap(traffic.latency_ms);
      requests = traffic.requests;
    }
    r.p50_ms = latency.empty() ? 0 : percentile(latency, 0.5);
    r.p99_ms = latency.empty() ? 0 : percentile(latency, 0.99);
    rows.push_back(r);
    std::fprintf(report, "%8.0f %8.1f %5d %7d %7d %10.1f %7.1f %8.2f %8.2f %8ld %7d %6.1f %s\n", r.t_s,
                 r.p.rss_mb, r.p.descriptors, r.p.sockets, r.p.threads, r.journal_kb, r.fps, r.p50_ms, r.p99_ms,
                 requests, r.map_keyframes, r.map_mb, r.cameras_ok ? "in" : "out");
    std::fflush(report);
  }
  stop = true;
  for (auto& t : clients) t.join();
  // The clients gone, their connections must be too.
  ProcessSample after_clients;
  for (int tries = 0; tries < 40; ++tries) {
    std::this_thread::sleep_for(std::chrono::milliseconds(250));
    after_clients = sample_process(d.pid());
    if (after_clients.sockets == before_clients.sockets) break;
  }

  std::vector<std::string> failed;
  if (!d.running()) failed.push_back("vodomd is gone:\n" + d.log_text());
  // Nothing acknowledged is missing.
  std::set<std::int64_t> listed;
  for (std::int64_t since = 0;;) {
    test::LineClient c(d.port());
    c.read_json(5);
    const json r = c.request(R"({"cmd":"snapshots","since":)" + std::to_string(since) + "}", 20);
    if (!r.value("ok", false)) {
      failed.push_back("snapshots: " + r.dump());
      break;
    }
    for (const json& s : r["snapshots"]) listed.insert(s.value("seq", std::int64_t{-1}));
    if (!r.value("more", false) || r["snapshots"].empty()) break;
    since = *listed.rbegin();
  }
  std::size_t missing = 0;
  for (std::int64_t seq : traffic.acknowledged) missing += !listed.count(seq);
  std::fprintf(report,
               "clients: %ld requests, %zu snapshots acknowledged (%zu listed, %zu missing), %ld refused with a "
               "reason, %ld unanswered or wrong, %ld clients vanished mid-way\n",
               traffic.requests, traffic.acknowledged.size(), listed.size(), missing, traffic.refusals,
               traffic.failures, traffic.vanished);
  if (missing > 0) failed.push_back(std::to_string(missing) + " acknowledged snapshots are missing");
  if (traffic.failures > 0) {
    std::string text = std::to_string(traffic.failures) + " requests unanswered or answered wrong";
    for (const std::string& p : traffic.problems) text += "\n  " + p;
    failed.push_back(text);
  }
  const int code = d.stop();
  if (code != 0) failed.push_back("vodomd did not stop cleanly on SIGTERM (status " + std::to_string(code) + ")");

  // No growth after the warm-up: resident memory within 5 MB of where it
  // stood then, descriptors and threads as they were (both cameras in).
  // The odometer's map of keyframes grows with the keyframes it cannot
  // merge until it holds its capacity: its own memory is set aside, and
  // held to its capacity instead. Where resident memory stood is the median of
  // the first three rows after the warm-up: one row alone can be a low
  // point (a run on a loaded machine: 5.3 MB under the row before and
  // 7.0 MB under the next, where the rest stayed within 1.3 MB), and a
  // leak still shows in the rows after (the suite's ten minutes judged from
  // 300 s, after vodomd's one rise of 10-12 MB in its first four minutes:
  // 1.5 MB a minute fails it by the last row).
  const Row* base = nullptr;
  for (const Row& r : rows) {
    if (r.map_keyframes > r.map_capacity) {
      failed.push_back("the map holds " + std::to_string(r.map_keyframes) + " keyframes, beyond its capacity of " +
                       std::to_string(r.map_capacity));
      break;
    }
  }
  std::vector<const Row*> judged;
  for (const Row& r : rows) {
    if (r.t_s < o.warmup_s || (!base && !r.cameras_ok)) continue;
    if (!base) base = &r;
    judged.push_back(&r);
  }
  const auto beside_map = [](const Row* r) { return r->p.rss_mb - r->map_mb; };
  const std::size_t first = std::min<std::size_t>(3, judged.size());
  if (first > 0) {
    std::vector<double> levels;
    for (std::size_t i = 0; i < first; ++i) levels.push_back(beside_map(judged[i]));
    std::sort(levels.begin(), levels.end());
    const double level = levels[levels.size() / 2];
    for (std::size_t i = first; i < judged.size(); ++i) {
      const double grown = beside_map(judged[i]) - level;
      if (grown > 5.0) {
        char text[300];
        std::snprintf(text, sizeof text,
                      "resident memory beside the map grew by %.1f MB: %.1f MB beside the map (the median of the "
                      "rows at t=%.0f-%.0f s), %.1f MB (%.1f MB, map %.1f MB) at t=%.0f s",
                      grown, level, judged.front()->t_s, judged[first - 1]->t_s, beside_map(judged[i]),
                      judged[i]->p.rss_mb, judged[i]->map_mb, judged[i]->t_s);
        failed.push_back(text);
        break;
      }
    }
  }
  // Full, the map holds its memory too (a keyframe giving way for each one
  // kept). Its size swings as it does so, over minutes, not rows: anywhere
  // from 13.8 to 17.8 MB at 150 keyframes within one run, rising and
  // falling (the newest 16 keyframes keep every feature they were made
  // with, the older ones at most 300, so the map's size follows the
  // features of what it saw last). Its own bytes are counted exactly (no
  // allocator warm-up), so every full row counts, from the first. Growth is
  // the last third of them lying wholly above the first third by more than
  // a fifth: the most a swing has lifted it is 15 % (14.8 -> 17.0 MB, the
  // run that failed the 2 MB rule), plus a margin. Coarse (on the rows of
  // four runs, a steady 1 MB a minute over ten minutes passes most), but
  // what leaks from a map leaks by keyframes: the images a keyframe gives
  // up are 0.66 MB at 640x512, and the replay fills all 150 within the
  // first minute.
  std::vector<const Row*> full;
  for (const Row& r : rows)
    if (r.map_capacity > 0 && r.map_keyframes >= r.map_capacity) full.push_back(&r);
  if (full.size() >= 3) {
    const auto last = static_cast<std::ptrdiff_t>(full.size() / 3);
    const auto by_size = [](const Row* a, const Row* b) { return a->map_mb < b->map_mb; };
    const Row* ceiling = *std::max_element(full.begin(), full.begin() + last, by_size);
    const Row* floor = *std::min_element(full.end() - last, full.end(), by_size);
    if (floor->map_mb > 1.2 * ceiling->map_mb) {
      char text[240];
      std::snprintf(text, sizeof text,
                    "the full map grew: at least %.1f MB from t=%.0f s on, against at most %.1f MB (t=%.0f s) "
                    "until t=%.0f s",
                    floor->map_mb, (*(full.end() - last))->t_s, ceiling->map_mb, ceiling->t_s,
                    (*(full.begin() + last - 1))->t_s);
      failed.push_back(text);
    }
  } else {
    std::fprintf(report, "the map was full on %zu rows: too few to judge its growth (at least 3)\n", full.size());
  }
  if (!base) failed.push_back("no row after the warm-up with both cameras in: run longer than --warmup-s");
  for (const Row& r : rows) {
    if (!base || r.t_s <= base->t_s || !r.cameras_ok) continue;
    if (r.p.descriptors != base->p.descriptors || r.p.threads != base->p.threads) {
      char text[200];
      std::snprintf(text, sizeof text, "at t=%.0f s: %d descriptors and %d threads, against %d and %d at t=%.0f s",
                    r.t_s, r.p.descriptors, r.p.threads, base->p.descriptors, base->p.threads, base->t_s);
      failed.push_back(text);
    }
  }
  if (after_clients.sockets != before_clients.sockets)
    failed.push_back("with every client gone " + std::to_string(after_clients.sockets) + " sockets are open, against " +
                     std::to_string(before_clients.sockets) + " before the first came");
  for (const std::string& f : failed) std::fprintf(report, "FAILED: %s\n", f.c_str());
  if (failed.empty()) std::fprintf(report, "passed: no growth after the warm-up, nothing acknowledged lost\n");
  std::fflush(report);
  return failed.empty() ? 0 : 1;
}

int driver(int argc, char** argv) {
  Options o;
  try {
    o = parse(argc, argv);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "vodom-soak: %s\n", e.what());
    return 2;
  }
  const fs::path work = o.out.empty() ? fs::temp_directory_path() / ("vodom-soak-" + std::to_string(::getpid()))
                                      : fs::path(o.out);
  fs::create_directories(work);
  std::FILE* report = stdout;
  try {
    if (o.measure_s > 0) measure(o, work, report);
    const int code = soak(o, work, report);
    if (o.out.empty()) fs::remove_all(work);
    return code;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "vodom-soak: %s\n", e.what());
    return 1;
  }
}

}  // namespace
}  // namespace vodom

int main(int argc, char** argv) {
  for (int i = 1; i < argc; ++i)
    if (std::strcmp(argv[i], "--soak-child") == 0) return vodom::daemon_child(argc, argv);
  return vodom::driver(argc, argv);
}
