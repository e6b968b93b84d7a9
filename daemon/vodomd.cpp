// vodomd: the odometer service (docs/product.md, docs/api.md, docs/cli.md). Opens the source,
// starts the capture and odometry threads, serves the API, tells systemd how
// it is doing (READY, WATCHDOG while both threads make progress, STATUS,
// STOPPING) and stops cleanly on SIGTERM.
#include <malloc.h>
#include <systemd/sd-daemon.h>

#include <utility>  // before Asio: Boost 1.74 with C++20 needs it (std::exchange)

#include <boost/asio.hpp>
#include <boost/program_options.hpp>
#include <iostream>
#include <opencv2/core/utility.hpp>

#include "core/calibration.h"
#include "daemon/config.h"
#include "daemon/journal.h"
#include "daemon/notify.h"
#include "daemon/log.h"
#include "daemon/pipeline.h"
#include "daemon/http.h"
#include "daemon/server.h"
#include "daemon/state.h"
#include "daemon/vodomd.h"
#include "drivers/source_spec.h"
#include "drivers/stereo_cameras.h"

#ifndef VODOM_VERSION
#define VODOM_VERSION "unknown"
#endif

namespace po = boost::program_options;
namespace asio = boost::asio;

namespace vodom {
namespace {

std::unique_ptr<FrameSource> open_cameras(const Config& config, const CameraSystem& system) {
  StereoCameraOptions o;
  o.calibration = load_stereo_calibration(config.calibration);
  const auto size = parse_image_size(config.camera_size);
  if (!size) throw ConfigError("key 'camera_size': expected WIDTHxHEIGHT, got '" + config.camera_size + "'");
  CameraSettings settings;
  settings.size = *size;
  settings.fps = config.camera_fps;
  if (config.exposure_us > 0) settings.exposure_us = config.exposure_us;
  if (config.gain >= 0) settings.gain = config.gain;
  settings.flip = config.flip;
  auto selector = [](const std::string& key, const std::string& text) {
    try {
      return parse_camera_selector(text);
    } catch (const std::invalid_argument& e) {
      throw ConfigError("key '" + key + "': " + e.what());
    }
  };
  o.left = {"left", selector("left_camera", config.left_camera), settings};
  o.right = {"right", selector("right_camera", config.right_camera), settings};
  o.tolerance_ns = static_cast<std::int64_t>(config.pairing_tolerance_ms * 1e6);
  if (system.io && system.directory)
    return std::make_unique<StereoCameraSource>(std::move(o), *system.io, *system.directory);
  return StereoCameraSource::open(std::move(o));
}

std::unique_ptr<FrameSource> open_source(const Config& config, const CameraSystem& system) {
  if (config.source == "v4l2") return open_cameras(config, system);
  const auto size = parse_image_size(config.synthetic_size);
  if (!size)
    throw ConfigError("key 'synthetic_size': expected WIDTHxHEIGHT, got '" + config.synthetic_size + "'");
  return open_source_spec(config.source, *size);
}

// Never waits for the manager (daemon/notify.h); says once when it drops.
void notify(const std::string& text) {
  static bool told = false;
  const NotifyResult r = notify_manager(text);
  if ((r == NotifyResult::dropped || r == NotifyResult::failed) && !told) {
    log::warning(std::string("the service manager's notification socket ") +
                 (r == NotifyResult::dropped ? "is full" : "cannot be written") +
                 ": messages to it are dropped, not waited for");
    told = true;
  }
}

}  // namespace

int vodomd_main(int argc, char** argv, const CameraSystem& cameras) {
  std::string config_path, source, listen, state_dir, unix_socket;
  bool loop = false, realtime = false, print_config = false;
  std::vector<std::string> sets;
  po::options_description o("vodomd options");
  o.add_options()("help,h", "this help")("config", po::value(&config_path), "config file (key = value)")(
      "source", po::value(&source), "v4l2 | sequence folder | synthetic:SCENARIO")(
      "listen", po::value(&listen), "TCP address(es), HOST:PORT[,HOST:PORT]")(
      "unix-socket", po::value(&unix_socket), "Unix socket path ('' for none)")(
      "state-dir", po::value(&state_dir), "where snapshots are kept")("loop", po::bool_switch(&loop),
                                                                      "replays start over at their end")(
      "realtime", po::bool_switch(&realtime), "replays are paced at their own frame rate")(
      "set", po::value(&sets)->composing(), "KEY=VALUE: any config key")(
      "print-config", po::bool_switch(&print_config), "print the documented config keys and exit");
  po::variables_map vm;
  try {
    po::store(po::parse_command_line(argc, argv, o), vm);
    po::notify(vm);
  } catch (const po::error& e) {
    std::cerr << "vodomd: " << e.what() << "\n" << o << "\n";
    return 2;
  }
  if (vm.count("help")) {
    std::cout << "vodomd --config FILE | [--source SPEC] [--listen ADDR:PORT] [--state-dir DIR]\n"
              << o << "\n";
    return 0;
  }
  if (print_config) {
    std::cout << config_reference();
    return 0;
  }

  Config config;
  try {
    if (!config_path.empty()) config = load_config(config_path);
    if (vm.count("source")) config.source = source;
    if (vm.count("listen")) set_config_value(config, "listen", listen);
    if (vm.count("unix-socket")) config.unix_socket = unix_socket;
    if (vm.count("state-dir")) config.state_dir = state_dir;
    if (loop) config.loop = true;
    if (realtime) config.realtime = true;
    for (const std::string& kv : sets) {
      const auto eq = kv.find('=');
      if (eq == std::string::npos) throw ConfigError("--set expects KEY=VALUE, got '" + kv + "'");
      set_config_value(config, kv.substr(0, eq), kv.substr(eq + 1));
    }
  } catch (const ConfigError& e) {
    log::error(e.what());
    return 2;
  }

  try {
    Journal journal(config.state_dir);
    for (const std::string& r : journal.recovery_report()) log::warning(r);
    if (const JournalStatus js = journal.status(); !js.problem.empty()) {
      // Odometry and pose go on; snapshots are refused until it can be written.
      log::error(js.problem + (js.readable ? "; its " + std::to_string(js.records) + " snapshots can be read" : "") +
                 "; snapshots are refused until it can be written, and it is tried again every second");
    } else {
      log::info(journal.path() + ": " + std::to_string(journal.last_seq()) + " snapshots");
    }

    StereoAlignment alignment;
    if (!config.alignment.empty()) alignment = load_stereo_alignment(config.alignment);
    // Threads per frame (docs/product.md, "A daemon that runs for weeks").
    cv::setNumThreads(config.threads > 0 ? config.threads : -1);  // -1: OpenCV's default, one per core
    const Profile profile = profile_named(config.profile);
    std::unique_ptr<FrameSource> src = open_source(config, cameras);
    log::info("source: " + src->describe());
    PipelineOptions options;
    options.loop = config.loop;
    options.realtime = config.realtime;
    options.live = src->live();
    options.stall_timeout_s = config.stall_timeout_s;
    options.history_s = config.history_s;
    StartState start = decide_start(config.state_dir, journal.last_epoch(), config.resume_within_s, seconds(wall_ns()));
    for (const std::string& note : start.notes) log::info(note);
    options.start_pose = start.pose;
    Pipeline pipeline(std::move(src), profile, alignment, options, start.epoch);

    asio::io_context io;
    Server server(io, config, pipeline, journal, VODOM_VERSION, start.site);
    server.listen();
    HttpServer status_page(io, server);
    status_page.listen();
    pipeline.start();
    notify("READY=1\nSTATUS=running: " + pipeline.source_description());

    asio::signal_set signals(io, SIGTERM, SIGINT);
    signals.async_wait([&](const boost::system::error_code& ec, int signal) {
      if (ec) return;
      log::info(std::string("stopping on ") + (signal == SIGTERM ? "SIGTERM" : "SIGINT"));
      notify("STOPPING=1");
      status_page.stop();
      server.stop();
      io.stop();
    });

    // Watchdog: only while both threads make progress; otherwise say why.
    std::uint64_t watchdog_usec = 0;
    const bool watchdog = sd_watchdog_enabled(0, &watchdog_usec) > 0 && watchdog_usec > 0;
    const auto period = std::chrono::microseconds(watchdog ? watchdog_usec / 2 : 1'000'000);
    asio::steady_timer tick(io);
    std::string last_status;
    auto last_trim = std::chrono::steady_clock::now();
    std::function<void()> on_tick = [&] {
      // Once a minute, the memory the allocator holds free goes back to the
      // system: a keyframe's work and a relocalization over the map leave
      // megabytes of it behind at their high-water mark (a looping replay:
      // 8.6 MB after a camera came back, all of it free), and a box that
      // runs for weeks should show what it holds, not what it once held.
      if (std::chrono::steady_clock::now() - last_trim >= std::chrono::seconds(60)) {
        malloc_trim(0);
        last_trim = std::chrono::steady_clock::now();
      }
      const double capture_idle = pipeline.capture_idle_s(), worker_idle = pipeline.worker_idle_s();
      const bool healthy = capture_idle < config.stall_timeout_s && worker_idle < config.stall_timeout_s;
      const PipelineStats st = pipeline.stats();
      std::string status;
      if (!healthy) {
        status = capture_idle >= config.stall_timeout_s
                     ? "stalled: no progress from the source for " +
                           std::to_string(static_cast<int>(capture_idle)) + " s"
                     : "stalled: the odometry worker is stuck";
      } else if (st.source_ended) {
        status = "idle: the source has ended";
      } else {
        const Latest l = pipeline.latest();
        char text[160];
        std::snprintf(text, sizeof text, "%s, %.1f fps, %d features, %zu clients", to_string(l.tracking),
                      st.pipeline_fps, l.features, server.sessions());
        status = text;
      }
      std::string message;
      if (healthy && watchdog) message = "WATCHDOG=1\n";
      if (status != last_status) {
        message += "STATUS=" + status;
        if (!healthy) log::error(status);
        last_status = status;
      }
      if (!message.empty()) notify(message);
      tick.expires_after(period);
      tick.async_wait([&](const boost::system::error_code& ec) {
        if (!ec) on_tick();
      });
    };
    on_tick();

    io.run();
    pipeline.stop();
    log::info("stopped");
    return 0;
  } catch (const std::exception& e) {
    log::error(e.what());
    notify(std::string("STATUS=failed: ") + e.what());
    return 1;
  }
}

}  // namespace vodom
