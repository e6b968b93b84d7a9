// Each profile runs in a forked child with its own copy of the frames; the
// child's peak resident memory is reset once they are copied
// (/proc/self/clear_refs) and its figures come back over a pipe as one JSON line.
#include "daemon/bench.h"

#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cstring>
#include <fstream>
#include <functional>
#include <optional>
#include <stdexcept>

#include "core/metrics.h"
#include "core/pose_graph.h"
#include "core/profile.h"

namespace vodom {
namespace {

// A "VmRSS:" or "VmHWM:" line of /proc/self/status, in MiB; 0 when unreadable.
double status_mb(const std::string& key) {
  std::ifstream in("/proc/self/status");
  std::string line;
  while (std::getline(in, line)) {
    if (line.rfind(key, 0) == 0) return std::stod(line.substr(key.size())) / 1024.0;
  }
  throw std::runtime_error("/proc/self/status has no " + key + " line: cannot measure memory");
}

nlohmann::json share_json(const ProfileFigures::Share& s) {
  return {{"frames", s.frames}, {"p50", s.p50_ms}, {"p99", s.p99_ms}, {"max", s.max_ms}};
}

ProfileFigures::Share share_from(const nlohmann::json& j) {
  ProfileFigures::Share s;
  s.frames = j.at("frames");
  s.p50_ms = j.at("p50");
  s.p99_ms = j.at("p99");
  s.max_ms = j.at("max");
  return s;
}

ProfileFigures::Share share_of(const std::vector<double>& ms) {
  ProfileFigures::Share s;
  s.frames = static_cast<int>(ms.size());
  s.p50_ms = percentile(ms, 0.50);
  s.p99_ms = percentile(ms, 0.99);
  s.max_ms = ms.empty() ? 0.0 : *std::max_element(ms.begin(), ms.end());
  return s;
}

nlohmann::json figures_json(const ProfileFigures& f) {
  return {{"profile", f.profile},
          {"keyframe", share_json(f.keyframe)},
          {"other", share_json(f.other)},
          {"closure", share_json(f.closure)},
          {"to_pose", share_json(f.to_pose)},
          {"frames", f.frames},
          {"fps", f.fps},
          {"p50", f.p50_ms},
          {"p99", f.p99_ms},
          {"max", f.max_ms},
          {"first", f.first_frame_ms},
          {"rss", f.peak_rss_mb},
          {"features", f.features},
          {"map_keyframes", f.map_keyframes},
          {"map_mb", f.map_mb},
          {"lost", f.lost}};
}

ProfileFigures figures_from(const nlohmann::json& j) {
  ProfileFigures f;
  f.profile = j.at("profile");
  f.frames = j.at("frames");
  f.fps = j.at("fps");
  f.p50_ms = j.at("p50");
  f.p99_ms = j.at("p99");
  f.max_ms = j.at("max");
  f.first_frame_ms = j.at("first");
  f.peak_rss_mb = j.at("rss");
  f.features = j.at("features");
  f.map_keyframes = j.at("map_keyframes");
  f.map_mb = j.at("map_mb");
  f.lost = j.at("lost");
  f.keyframe = share_from(j.at("keyframe"));
  f.other = share_from(j.at("other"));
  f.closure = share_from(j.at("closure"));
  f.to_pose = share_from(j.at("to_pose"));
  return f;
}

ProfileFigures run_profile(const std::vector<StereoFrame>& shared_frames,
                           const StereoCalibration& calibration, const std::string& profile) {
  // Frames of its own, as in the daemon, where the capture thread allocates
  // them: reading pages shared copy-on-write with the parent measurably
  // slows the rectification.
  std::vector<StereoFrame> frames;
  frames.reserve(shared_frames.size());
  for (const StereoFrame& f : shared_frames) {
    StereoFrame own = f;
    own.left = f.left.clone();
    own.right = f.right.clone();
    frames.push_back(std::move(own));
  }
  { std::ofstream("/proc/self/clear_refs") << "5"; }  // peak RSS := current RSS
  const double rss_start = status_mb("VmRSS:");
  ProfileFigures f;
  f.profile = profile;
  const std::unique_ptr<Odometer> odometer = make_odometer(calibration, profile_named(profile));
  std::vector<double> latency, to_pose_ms, keyframe_ms, other_ms, closure_ms;
  double total = 0.0, tracked = 0.0;
  for (const StereoFrame& frame : frames) {
    // As vodomd runs it: the pose first, then the keyframe's own work.
    const auto start = std::chrono::steady_clock::now();
    OdometryResult result = odometer->track(frame);
    const auto tracked_at = std::chrono::steady_clock::now();
    if (std::optional<OdometryResult> finished = odometer->finish()) result = std::move(*finished);
    const auto end = std::chrono::steady_clock::now();
    const double ms = std::chrono::duration<double, std::milli>(end - start).count();
    const double pose_ms = std::chrono::duration<double, std::milli>(tracked_at - start).count();
    tracked += result.tracked;
    f.lost += result.state == TrackingState::lost;
    if (f.frames++ == 0) {
      f.first_frame_ms = ms;
      continue;
    }
    total += ms;
    latency.push_back(ms);
    to_pose_ms.push_back(pose_ms);
    (result.keyframe ? keyframe_ms : other_ms).push_back(ms);
    if (result.loop_closed) closure_ms.push_back(ms);
  }
  f.keyframe = share_of(keyframe_ms);
  f.other = share_of(other_ms);
  f.closure = share_of(closure_ms);
  f.to_pose = share_of(to_pose_ms);
  f.fps = total > 0 ? 1e3 * static_cast<double>(latency.size()) / total : 0.0;
  f.p50_ms = percentile(latency, 0.50);
  f.p99_ms = percentile(latency, 0.99);
  f.max_ms = latency.empty() ? 0.0 : *std::max_element(latency.begin(), latency.end());
  f.features = f.frames > 1 ? tracked / (f.frames - 1) : 0.0;
  f.peak_rss_mb = status_mb("VmHWM:") - rss_start;
  f.map_keyframes = static_cast<int>(odometer->map_keyframes());
  f.map_mb = static_cast<double>(odometer->map_bytes()) / (1024.0 * 1024.0);
  return f;
}

// Everything written to `fd` until the other end closes it.
std::string read_all(int fd) {
  std::string text;
  char buffer[4096];
  for (;;) {
    const ssize_t n = read(fd, buffer, sizeof buffer);
    if (n > 0)
      text.append(buffer, static_cast<std::size_t>(n));
    else if (n == 0 || errno != EINTR)
      break;
  }
  close(fd);
  return text;
}

void write_all(int fd, const std::string& text) {
  for (std::size_t done = 0; done < text.size();) {
    const ssize_t n = write(fd, text.data() + done, text.size() - done);
    if (n <= 0 && errno != EINTR) break;
    if (n > 0) done += static_cast<std::size_t>(n);
  }
}

// Runs `work` in a forked child and returns what it returned. Throws
// std::runtime_error, starting with `what`, with the exception's message
// when `work` threw, or the signal that ended the child.
std::string in_child(const std::string& what, const std::function<std::string()>& work) {
  int fds[2];
  if (pipe(fds) != 0) throw std::runtime_error(std::string("pipe: ") + std::strerror(errno));
  const pid_t pid = fork();
  if (pid < 0) throw std::runtime_error(std::string("fork: ") + std::strerror(errno));
  if (pid == 0) {
    close(fds[0]);
    int code = 0;
    std::string text;
    try {
      text = work();
    } catch (const std::exception& e) {
      text = e.what();
      code = 1;
    }
    write_all(fds[1], text);
    _exit(code);
  }
  close(fds[1]);
  const std::string text = read_all(fds[0]);
  int status = 0;
  while (waitpid(pid, &status, 0) < 0 && errno == EINTR) {
  }
  if (WIFEXITED(status) && WEXITSTATUS(status) == 0) return text;
  throw std::runtime_error(what + ": " +
                           (WIFSIGNALED(status) ? "killed by signal " + std::to_string(WTERMSIG(status))
                            : text.empty()      ? std::string("failed")
                                                : text));
}

ProfileFigures run_in_child(const std::vector<StereoFrame>& frames, const StereoCalibration& calibration,
                            const std::string& profile) {
  const std::string text = in_child(
      "profile " + profile, [&] { return figures_json(run_profile(frames, calibration, profile)).dump(); });
  const nlohmann::json j = nlohmann::json::parse(text, nullptr, false);
  if (j.is_discarded()) throw std::runtime_error("profile " + profile + ": no result");
  return figures_from(j);
}

double median(std::vector<double> values) {
  std::sort(values.begin(), values.end());
  return values.empty() ? 0.0 : values[(values.size() - 1) / 2];
}

}  // namespace

void render_in_child(const synth::SynthOptions& options, const std::string& out_dir, int frames) {
  in_child("rendering " + options.scenario, [&] {
    synth::SyntheticSource source(options);
    synth::write_sequence(source, out_dir, {}, frames);
    return std::string();
  });
}

std::vector<ProfileFigures> bench_profiles(const std::vector<StereoFrame>& frames,
                                           const StereoCalibration& calibration,
                                           const std::vector<std::string>& profiles, int rounds) {
  for (const std::string& profile : profiles) profile_named(profile);  // unknown names fail here
  std::vector<std::vector<ProfileFigures>> runs(profiles.size());
  for (int round = 0; round < std::max(1, rounds); ++round) {
    for (std::size_t p = 0; p < profiles.size(); ++p) {
      runs[p].push_back(run_in_child(frames, calibration, profiles[p]));
    }
  }
  std::vector<ProfileFigures> out;
  for (std::vector<ProfileFigures>& run : runs) {
    std::vector<double> fps;
    for (const ProfileFigures& f : run) fps.push_back(f.fps);
    std::vector<ProfileFigures> by_speed = run;
    std::sort(by_speed.begin(), by_speed.end(),
              [](const ProfileFigures& a, const ProfileFigures& b) { return a.fps < b.fps; });
    ProfileFigures chosen = by_speed[(by_speed.size() - 1) / 2];
    chosen.fps_rounds = fps;
    out.push_back(std::move(chosen));
  }
  return out;
}

nlohmann::ordered_json bench_json(const std::vector<ProfileFigures>& figures, cv::Size size) {
  nlohmann::ordered_json j;
  j["frames"] = figures.empty() ? 0 : figures.front().frames;
  j["size"] = {size.width, size.height};
  j["rounds"] = figures.empty() ? 0 : figures.front().fps_rounds.size();
  nlohmann::ordered_json profiles = nlohmann::ordered_json::object();
  const ProfileFigures* seed = nullptr;
  const ProfileFigures* standard = nullptr;
  for (const ProfileFigures& f : figures) {
    profiles[f.profile] = {{"fps", f.fps},
                           {"latency_ms",
                            {{"p50", f.p50_ms},
                             {"p99", f.p99_ms},
                             {"max", f.max_ms},
                             {"keyframe", share_json(f.keyframe)},
                             {"other", share_json(f.other)},
                             {"closure", share_json(f.closure)},
                             {"to_pose", share_json(f.to_pose)}}},
                           {"first_frame_ms", f.first_frame_ms},
                           {"peak_rss_mb", f.peak_rss_mb},
                           {"features", f.features},
                           {"map", {{"keyframes", f.map_keyframes}, {"mb", f.map_mb}}},
                           {"lost", f.lost},
                           {"fps_rounds", f.fps_rounds}};
    if (f.profile == "seed") seed = &f;
    if (f.profile == "default") standard = &f;
  }
  j["profiles"] = profiles;
  // Round by round, the two profiles ran next to each other: the ratio of each
  // round compares them under the same conditions.
  std::vector<double> ratios;
  if (seed && standard) {
    for (std::size_t r = 0; r < seed->fps_rounds.size() && r < standard->fps_rounds.size(); ++r) {
      if (seed->fps_rounds[r] > 0) ratios.push_back(standard->fps_rounds[r] / seed->fps_rounds[r]);
    }
  }
  j["ratio"] = ratios.empty() ? nlohmann::ordered_json(nullptr) : nlohmann::ordered_json(median(ratios));
  return j;
}

GraphFigures bench_pose_graph(int keyframes, const std::string& shape, int rounds) {
  if (keyframes < 2) throw std::invalid_argument("a pose graph needs at least 2 keyframes");
  if (shape != "day" && shape != "laps") throw std::invalid_argument("unknown graph shape '" + shape + "' (day, laps)");
  if (rounds < 1) throw std::invalid_argument("at least one round");
  const KeyframeParams params = std::get<KeyframeParams>(profile_named("default").params);
  const int lap = shape == "day" ? 500 : 200;
  const double step_m = 0.2, radius = lap * step_m / (2 * M_PI);
  // The truth: round and round a circle of `lap` keyframes, rising 1 mm a
  // keyframe so that no two laps are the same place.
  std::vector<Pose> truth(static_cast<std::size_t>(keyframes));
  for (int i = 0; i < keyframes; ++i) {
    const double a = 2 * M_PI * i / lap;
    Pose& T = truth[static_cast<std::size_t>(i)];
    T.linear() = Eigen::AngleAxisd(a, Eigen::Vector3d::UnitY()).toRotationMatrix();
    T.translation() = Eigen::Vector3d(radius * std::sin(a), -0.001 * i, radius * (1 - std::cos(a)));
  }
  auto between = [&](int a, int b) {
    return truth[static_cast<std::size_t>(a)].inverse(Eigen::Isometry) * truth[static_cast<std::size_t>(b)];
  };
  auto information = [](double sigma_m, double sigma_rad) {
    Matrix6 I = Matrix6::Zero();
    I.diagonal() << Eigen::Vector3d::Constant(1 / (sigma_m * sigma_m)),
        Eigen::Vector3d::Constant(1 / (sigma_rad * sigma_rad));
    return I;
  };
  PoseGraph g;
  g.T_origin_node.push_back(truth.front());
  const Pose bias(Eigen::AngleAxisd(0.01 * M_PI / 180, Eigen::Vector3d::UnitY()).toRotationMatrix());
  for (int i = 1; i < keyframes; ++i) {
    Pose step = between(i - 1, i);
    step.translation() *= 1.01;
    step = step * bias;
    // As uncertain as it is wrong, with the graph's floors (KeyframeOdometer::edge_noise).
    const double sigma_m = std::hypot(0.01 * step_m, params.loop.floor_m);
    const double sigma_rad = std::hypot(0.01 * M_PI / 180, params.loop.floor_deg * M_PI / 180);
    g.edges.push_back({i - 1, i, step, information(sigma_m, sigma_rad)});
    g.T_origin_node.push_back(g.T_origin_node.back() * step);
  }
  const Matrix6 closure_information = information(0.001, 0.05 * M_PI / 180);
  auto close = [&](int from, int to) {
    if (from >= 0 && to < keyframes && from < to) g.edges.push_back({from, to, between(from, to), closure_information});
  };
  if (shape == "laps") {
    for (int i = lap; i < keyframes; i += 5) close(i - lap, i);
  } else {
    for (int i = lap; i < keyframes; i += lap) {
      for (int k = 0; k < 3; ++k) close(5 * k, i + 5 * k);
      for (int k = 0; k < 4; ++k) close(i - 100 + 5 * k, i + 100 + 5 * k);
    }
  }
  g.fixed.assign(static_cast<std::size_t>(keyframes), false);
  g.fixed.front() = true;

  GraphFigures f;
  f.shape = shape;
  f.keyframes = keyframes;
  f.edges = static_cast<int>(g.edges.size());
  f.closures = f.edges - (keyframes - 1);
  auto error_m = [&](const PoseGraph& graph, std::size_t i) {
    return (graph.T_origin_node[i].translation() - truth[i].translation()).norm();
  };
  auto largest_error_mm = [&](const PoseGraph& graph) {
    double worst = 0;
    for (std::size_t i = 0; i < truth.size(); ++i) worst = std::max(worst, error_m(graph, i));
    return 1e3 * worst;
  };
  // What the closures measure against what the poses say: the misfit the
  // solve takes out.
  auto closed_error_mm = [&](const PoseGraph& graph) {
    double worst = 0;
    for (std::size_t e = static_cast<std::size_t>(keyframes - 1); e < graph.edges.size(); ++e) {
      const PoseGraphEdge& c = graph.edges[e];
      const Pose T = graph.T_origin_node[static_cast<std::size_t>(c.from)].inverse(Eigen::Isometry) *
                     graph.T_origin_node[static_cast<std::size_t>(c.to)];
      worst = std::max(worst, (T.translation() - c.T_from_to.translation()).norm());
    }
    return 1e3 * worst;
  };
  f.error_before_mm = largest_error_mm(g);
  f.closed_before_mm = closed_error_mm(g);
  using Clock = std::chrono::steady_clock;
  auto ms = [](Clock::time_point a, Clock::time_point b) { return std::chrono::duration<double, std::milli>(b - a).count(); };
  // Every round solves the same graph from the same poses; the figures of
  // the result are the last round's.
  PoseGraph solved;
  std::optional<std::vector<Matrix6>> covariances;
  for (int r = 0; r < rounds; ++r) {
    solved = g;
    const auto t0 = Clock::now();
    const PoseGraphReport report = optimize_pose_graph(solved, params.loop.iterations);
    const auto t1 = Clock::now();
    covariances = pose_graph_covariances(solved);
    const auto t2 = Clock::now();
    if (!report.solved || !covariances) throw std::runtime_error("the pose graph could not be solved");
    f.solve_rounds.push_back(ms(t0, t1));
    f.covariance_rounds.push_back(ms(t1, t2));
    f.iterations = report.iterations;
  }
  f.error_after_mm = largest_error_mm(solved);
  f.closed_after_mm = closed_error_mm(solved);
  for (const Matrix6& C : *covariances)
    f.sigma_far_mm = std::max(f.sigma_far_mm, 1e3 * std::sqrt(C.topLeftCorner<3, 3>().trace()));
  f.solve_ms = median(f.solve_rounds);
  f.covariances_ms = median(f.covariance_rounds);
  return f;
}

nlohmann::ordered_json graph_json(const GraphFigures& f) {
  nlohmann::ordered_json j;
  j["graph"] = {{"shape", f.shape}, {"keyframes", f.keyframes}, {"edges", f.edges}, {"closures", f.closures}};
  j["rounds"] = f.solve_rounds.size();
  j["solve_ms"] = f.solve_ms;
  j["iterations"] = f.iterations;
  j["covariances_ms"] = f.covariances_ms;
  j["error_mm"] = {{"before", f.error_before_mm}, {"after", f.error_after_mm}};
  j["closed_error_mm"] = {{"before", f.closed_before_mm}, {"after", f.closed_after_mm}};
  j["sigma_far_mm"] = f.sigma_far_mm;
  j["solve_rounds_ms"] = f.solve_rounds;
  j["covariances_rounds_ms"] = f.covariance_rounds;
  return j;
}

}  // namespace vodom
