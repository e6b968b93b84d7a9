// vodom: the command-line tool (docs/cli.md). Each subcommand is a thin
// layer over core/ and drivers/.
#include <unistd.h>

#include <algorithm>
#include <boost/program_options.hpp>
#include <cerrno>
#include <chrono>
#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <iostream>
#include <map>
#include <memory>
#include <opencv2/core/utility.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <string>
#include <vector>

#include "core/calibrate.h"
#include "core/geometry_fit.h"
#include "core/image.h"
#include "core/metrics.h"
#include "core/precision.h"
#include "core/profile.h"
#include "daemon/bench.h"
#include "daemon/client.h"
#include "daemon/report.h"
#include "drivers/point_files.h"
#include "drivers/recorded.h"
#include "drivers/source_spec.h"
#include "drivers/stereo_cameras.h"
#include "drivers/synthetic.h"
#include "drivers/trajectory_file.h"

namespace po = boost::program_options;

namespace vodom {
namespace {

// A usage mistake: reported with the subcommand's help, exit code 2.
struct UsageError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

cv::Size parse_size(const std::string& text) {
  const auto size = parse_image_size(text);
  if (!size) throw UsageError("--size should be WIDTHxHEIGHT (at least 16x16), got '" + text + "'");
  return *size;
}

po::variables_map parse(const std::vector<std::string>& args, const po::options_description& options,
                        const std::string& usage) {
  po::variables_map vm;
  try {
    po::store(po::command_line_parser(args).options(options).run(), vm);
    if (vm.count("help")) {
      std::cout << usage << "\n" << options << "\n";
      std::exit(0);
    }
    po::notify(vm);
  } catch (const po::error& e) {
    throw UsageError(std::string(e.what()) + "\nusage: " + usage);
  }
  return vm;
}

void print_warnings(FrameSource& source) {
  for (const std::string& w : source.take_warnings()) std::cerr << "warning: " << w << "\n";
}

int cmd_synth(const std::vector<std::string>& args) {
  std::string scenario, out, size = "1280x1024";
  int frames = 0;
  std::uint64_t seed = 1;
  double baseline = 0.12, noise = 1.0, hfov = 79.0;
  bool no_distortion = false;
  std::string misalign;
  po::options_description o("vodom synth options");
  std::string scenarios;
  for (const std::string& n : synth::scenario_names()) scenarios += (scenarios.empty() ? "" : ", ") + n;
  o.add_options()("help,h", "this help")("scenario", po::value(&scenario)->required(), scenarios.c_str())(
      "out", po::value(&out)->required(), "output folder (a vodom sequence)")(
      "size", po::value(&size), "image size WxH (default 1280x1024)")(
      "frames", po::value(&frames), "number of frames (default: the scenario's)")(
      "seed", po::value(&seed), "random seed for noise and exposure (default 1)")(
      "baseline", po::value(&baseline), "stereo baseline in metres (default 0.12)")(
      "hfov", po::value(&hfov), "horizontal field of view in degrees (default 79)")(
      "noise", po::value(&noise), "sensor noise, grey levels at mid-grey (default 1, or the scenario's own)")(
      "no-distortion", po::bool_switch(&no_distortion), "render without lens distortion")(
      "misalign", po::value(&misalign),
      "X,Y,Z: the right camera turned from where the calibration puts it by this rotation vector in its own "
      "axes, in degrees (a knocked rig)");
  synth::Conditions conditions;
  std::vector<std::string> covers;
  po::options_description day("conditions of a real day (any scenario)");
  day.add_options()("visitors", po::value(&conditions.visitors), "N people crossing the view, one after another")(
      "flicker", po::value(&conditions.flicker_hz), "light flicker in Hz (100 or 120: twice the mains)")(
      "rolling-shutter", po::bool_switch(&conditions.rolling_shutter), "the flicker as bands across the rows")(
      "exposure-steps", po::bool_switch(&conditions.exposure_steps),
      "automatic exposure jumping by +-1 EV, each camera by itself")(
      "blur", po::bool_switch(&conditions.blur), "motion blur over the exposure time")(
      "dim", po::bool_switch(&conditions.dim), "low light: three times the sensor noise")(
      "fast", po::bool_switch(&conditions.fast), "turns back and forth of +-45 deg at up to 120 deg/s")(
      "exposure-ms", po::value(&conditions.exposure_ms), "exposure time in ms for flicker and blur (default 4)")(
      "cover", po::value(&covers)->composing(),
      "FROM-TO: the lenses covered from FROM to TO seconds after the first frame (repeatable)");
  o.add(day);
  bool scans = false;
  int scan_every = 0;
  synth::ScanOptions scan;
  po::options_description laser("laser scans (docs/formats.md, \"Scans\")");
  laser.add_options()("scans", po::bool_switch(&scans),
                      "also write the scanner's point cloud at every station (where the rig stands still)")(
      "scan-every", po::value(&scan_every), "scan every N frames instead of at the stations")(
      "scan-step", po::value(&scan.step_deg), "the scanner's angular step in degrees (default 0.36)")(
      "scan-range", po::value(&scan.max_range_m), "the scanner's maximum range in metres (default 30)")(
      "scan-noise", po::value(&scan.range_sigma_m), "range noise, standard deviation in metres (default 0.002)");
  o.add(laser);
  const po::variables_map vm = parse(args, o, "vodom synth --scenario NAME --out DIR [--size WxH] [--frames N] [--seed N]");
  if (scan_every < 0) throw UsageError("--scan-every must not be negative (0: at the stations)");
  if (scan_every > 0) scans = true;
  if (!(scan.step_deg >= 0.05 && scan.step_deg <= 10)) throw UsageError("--scan-step must be within 0.05..10 degrees");
  if (!(scan.max_range_m > 0)) throw UsageError("--scan-range must be positive");
  if (!(scan.range_sigma_m >= 0 && scan.range_sigma_m < 1)) throw UsageError("--scan-noise must be within 0..1 m");
  if (conditions.visitors < 0) throw UsageError("--visitors must not be negative");
  if (conditions.flicker_hz < 0) throw UsageError("--flicker must not be negative");
  if (!(conditions.exposure_ms >= 0 && conditions.exposure_ms <= 1000)) throw UsageError("--exposure-ms must be within 0..1000");
  if (conditions.rolling_shutter && conditions.flicker_hz <= 0) throw UsageError("--rolling-shutter needs --flicker HZ");
  for (const std::string& cover : covers) {
    double from = 0, to = 0;
    char end = 0;
    if (std::sscanf(cover.c_str(), "%lf-%lf%c", &from, &to, &end) != 2 || !(from >= 0) || !(to > from))
      throw UsageError("--cover wants FROM-TO in seconds, FROM >= 0 and TO > FROM (e.g. --cover 10-12), not '" + cover + "'");
    conditions.covered_s.emplace_back(from, to);
  }
  synth::SynthOptions options;
  options.conditions = conditions;
  options.noise_given = vm.count("noise") > 0;
  options.scenario = scenario;
  options.rig.size = parse_size(size);
  options.rig.baseline_m = baseline;
  options.rig.noise_sigma = noise;
  options.rig.hfov_deg = hfov;
  options.rig.distortion = !no_distortion;
  if (!misalign.empty()) {
    cv::Vec3d m;
    char end = 0;
    if (std::sscanf(misalign.c_str(), "%lf,%lf,%lf%c", &m[0], &m[1], &m[2], &end) != 3 ||
        !(std::abs(m[0]) <= 5 && std::abs(m[1]) <= 5 && std::abs(m[2]) <= 5))
      throw UsageError("--misalign wants X,Y,Z in degrees, each within 5 (e.g. --misalign 0.1,0,0), not '" + misalign + "'");
    options.rig.misalign_deg = m;
  }
  options.frames = frames;
  options.seed = seed;
  if (frames < 0) throw UsageError("--frames must be positive");
  if (!(baseline > 0)) throw UsageError("--baseline must be positive");
  std::unique_ptr<synth::SyntheticSource> source;
  try {
    source = std::make_unique<synth::SyntheticSource>(options);
  } catch (const std::invalid_argument& e) {
    throw UsageError(e.what());
  }
  const bool tty = isatty(STDERR_FILENO);
  synth::write_sequence(*source, out, [&](int done, int total) {
    if (tty) std::fprintf(stderr, "\rrendering %s: %d/%d", scenario.c_str(), done, total);
  });
  if (tty) std::fprintf(stderr, "\n");
  const std::string day_text = conditions.describe();
  std::printf("wrote %s: %zu frames %dx%d, baseline %.3f m, hfov %.1f deg%s%s\n", out.c_str(), source->size(),
              options.rig.size.width, options.rig.size.height, baseline, source->calibration().hfov_deg(),
              day_text.empty() ? "" : "; ", day_text.c_str());
  if (scans) {
    std::vector<int> at;
    if (scan_every > 0) {
      for (int f = 0; f < static_cast<int>(source->size()); f += scan_every) at.push_back(f);
    } else {
      at = source->station_frames();
    }
    if (at.empty())
      throw UsageError("scenario " + scenario + " has no station (the rig never stands still for 10 frames): " +
                       "scan with --scan-every N");
    synth::write_scans(*source, out, at, scan, [&](int done, int total) {
      if (tty) std::fprintf(stderr, "\rscanning: %d/%d", done, total);
    });
    if (tty) std::fprintf(stderr, "\n");
    std::string listed;
    for (int f : at) listed += (listed.empty() ? "" : " ") + std::to_string(f);
    std::printf("wrote %zu scans to %s/scans (frames %s), the scanner's mount to %s/stereoAlign.yml\n", at.size(),
                out.c_str(), listed.c_str(), out.c_str());
  }
  return 0;
}

// Standing still as a recorded truth at the poses' own rate (the median of
// their intervals; 20 a second where they tell none) says it.
Stillness stillness_of(const Association& a) {
  std::vector<double> intervals;
  for (std::size_t i = 1; i < a.t_ns.size(); ++i)
    if (a.t_ns[i] > a.t_ns[i - 1]) intervals.push_back(1e-9 * static_cast<double>(a.t_ns[i] - a.t_ns[i - 1]));
  const double interval = percentile(intervals, 0.5);
  return stillness_at(interval > 0 ? 1.0 / interval : 20.0);
}

Association associate(const Trajectory& gt, const Trajectory& est, bool by_index, double max_gap_ms) {
  return by_index ? associate_by_index(gt, est)
                  : associate_by_time(gt, est, static_cast<std::int64_t>(max_gap_ms * 1e6));
}

std::vector<double> parse_lengths(const std::string& text) {
  std::vector<double> lengths;
  std::size_t pos = 0;
  while (pos < text.size()) {
    const std::size_t comma = text.find(',', pos);
    const std::string item = text.substr(pos, comma == std::string::npos ? std::string::npos : comma - pos);
    try {
      lengths.push_back(std::stod(item));
    } catch (const std::exception&) {
      throw UsageError("--lengths should be numbers separated by commas, got '" + text + "'");
    }
    if (!(lengths.back() > 0)) throw UsageError("--lengths must be positive");
    if (comma == std::string::npos) break;
    pos = comma + 1;
  }
  return lengths;
}

int cmd_run(const std::vector<std::string>& args) {
  std::string sequence, profile = "default", trajectory_out, online_out, format = "tum", size = "640x512", gt_out,
      log_out;
  int max_frames = 0;
  bool quiet = false, no_eval = false;
  po::options_description o("vodom run options");
  o.add_options()("help,h", "this help")("sequence", po::value(&sequence)->required(),
                                         "sequence folder (vodom, KITTI, EuRoC) or synthetic:SCENARIO")(
      "profile", po::value(&profile), "odometer profile: default (the keyframe method) or seed (the thesis)")(
      "trajectory", po::value(&trajectory_out),
      "write the trajectory here: every frame's pose as the odometer holds it at the end (a segment joined "
      "after a loss moves with it)")(
      "online", po::value(&online_out), "also write every frame's pose as it was reported at the time")(
      "format", po::value(&format), "trajectory format: tum (default) or kitti")(
      "log", po::value(&log_out), "write one CSV line per frame: state, features, inliers, residual, sigma, ...")(
      "groundtruth-out", po::value(&gt_out),
      "also write the sequence's ground truth (left rectified camera)")("max-frames", po::value(&max_frames),
                                                                        "stop after this many frames")(
      "size", po::value(&size), "image size for synthetic:SCENARIO (default 640x512)")(
      "no-eval", po::bool_switch(&no_eval), "do not print the accuracy against ground truth")(
      "quiet,q", po::bool_switch(&quiet), "no progress display");
  parse(args, o, "vodom run --sequence DIR [--profile seed|default] [--trajectory OUT] [--format tum|kitti]");
  TrajectoryFormat fmt;
  Profile chosen;
  try {
    fmt = parse_trajectory_format(format);
    chosen = profile_named(profile);
  } catch (const std::invalid_argument& e) {
    throw UsageError(e.what());
  }
  std::unique_ptr<FrameSource> source = open_source_spec(sequence, parse_size(size));
  print_warnings(*source);

  const std::unique_ptr<Odometer> odometer = make_odometer(source->calibration(), chosen);
  std::ofstream log;
  if (!log_out.empty()) {
    log.open(log_out);
    if (!log) throw SourceError(log_out + ": cannot write the frame log");
    log << "frame,t_s,state,motion,features,tracked,inliers,residual_px,residual_rms_m,sigma_m,keyframe,"
           "segment_start,quality,noise_sigma,cells_covered,segment,relocalized,loop_closed,jump_m,jump_deg,"
           "row_offset_px,row_worst_px\n";
  }
  Trajectory trajectory;
  MappedPoses mapped;  // each frame relative to its keyframe, for the poses as finally held
  RowsJudgement rows;  // the cameras' rows, judged as vodomd does
  std::map<TrackingState, int> states;
  const bool tty = !quiet && isatty(STDERR_FILENO);
  const std::size_t total = source->size();
  double odometry_seconds = 0.0;
  while (auto frame = source->next()) {
    print_warnings(*source);
    const auto start = std::chrono::steady_clock::now();
    const OdometryResult result = odometer->process(*frame);
    odometry_seconds += std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    trajectory.push_back({result.t_ns, result.T_origin_cam});
    mapped.add(result);
    ++states[result.state];
    if (log.is_open()) {
      log << result.index << ',' << format_seconds(result.t_ns) << ',' << to_string(result.state) << ','
          << to_string(result.motion) << ',' << result.features << ',' << result.tracked << ',' << result.inliers
          << ',' << result.residual_px << ',' << result.residual_rms_m << ',' << result.sigma_m << ','
          << (result.keyframe ? 1 : 0) << ',' << (result.segment_start ? 1 : 0) << ',' << result.quality << ','
          << result.noise_sigma << ',' << result.cells_covered << ',' << result.segment << ','
          << (result.relocalized ? 1 : 0) << ',' << (result.loop_closed ? 1 : 0) << ','
          << result.T_jump.translation().norm() << ','
          << Eigen::AngleAxisd(result.T_jump.rotation()).angle() * 180.0 / M_PI << ',';
      if (result.rows) {
        log << result.rows->offset_px << ',' << result.rows->worst_px << '\n';
      } else {
        log << ",\n";
      }
    }
    if (result.rows) rows.take(*result.rows);
    if (tty) {
      std::fprintf(stderr, "\rframe %zu/%zu  %-12s features %4d  tracked %4d  inliers %4d", trajectory.size(),
                   total, to_string(result.state), result.features, result.tracked, result.inliers);
    }
    if (max_frames > 0 && static_cast<int>(trajectory.size()) >= max_frames) break;
  }
  // As reported, and as the odometer finally holds them.
  const Trajectory online = trajectory;
  const std::vector<Pose> held = mapped.poses(*odometer);
  for (std::size_t i = 0; i < trajectory.size(); ++i) trajectory[i].T = held[i];
  print_warnings(*source);
  if (tty) std::fprintf(stderr, "\n");
  if (trajectory.empty()) throw SourceError(sequence + ": no frame could be read");
  if (log.is_open()) {
    log.close();
    if (!log) throw SourceError(log_out + ": writing the frame log failed");
    std::printf("frame log written to %s\n", log_out.c_str());
  }

  std::printf("%s\nprofile %s: %zu frames, %d tracking, %d lost, %.1f ms per frame (odometry only)\n",
              source->describe().c_str(), profile.c_str(), trajectory.size(), states[TrackingState::tracking],
              states[TrackingState::lost], 1e3 * odometry_seconds / static_cast<double>(trajectory.size()));
  if (rows.rows && rows.disagree) std::printf("warning: %s\n", rows_problem(*rows.rows).c_str());
  if (rows.rows && !rows.disagree) std::printf("%s\n", describe_rows(*rows.rows).c_str());
  if (!trajectory_out.empty()) {
    save_trajectory(trajectory_out, trajectory, fmt);
    std::printf("trajectory written to %s (%s)\n", trajectory_out.c_str(), format.c_str());
  }
  if (!online_out.empty()) {
    save_trajectory(online_out, online, fmt);
    std::printf("poses as reported written to %s (%s)\n", online_out.c_str(), format.c_str());
  }
  const std::optional<Trajectory> gt = source->groundtruth();
  if (!gt_out.empty()) {
    if (!gt) throw SourceError(sequence + ": the sequence has no ground truth to write");
    // Ground truth at the processed frames, in the same format as the trajectory.
    const Association a = associate_by_time(*gt, trajectory, 100'000'000);
    Trajectory out;
    for (std::size_t i = 0; i < a.groundtruth.size(); ++i) out.push_back({a.t_ns[i], a.groundtruth[i]});
    save_trajectory(gt_out, out, fmt);
    std::printf("ground truth written to %s (%s)\n", gt_out.c_str(), format.c_str());
  }
  if (gt && !no_eval) {
    const Association a = associate_by_time(*gt, trajectory, 100'000'000);
    if (a.dropped > 0) std::printf("%d frames have no ground truth within 100 ms\n", a.dropped);
    print_evaluation(std::cout, evaluate(a.groundtruth, a.estimate, {}, stillness_of(a)));
  }
  return 0;
}

// The `state` column of a `vodom run --log` file, as lost or not per frame.
std::vector<bool> lost_frames(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw SourceError(path + ": cannot read the frame log");
  std::string line;
  if (!std::getline(in, line) || line.rfind("frame,t_s,state,", 0) != 0)
    throw SourceError(path + ": not a frame log of `vodom run --log` (its header is missing)");
  std::vector<bool> lost;
  for (int number = 2; std::getline(in, line); ++number) {
    const std::size_t a = line.find(','), b = a == std::string::npos ? a : line.find(',', a + 1);
    const std::size_t c = b == std::string::npos ? b : line.find(',', b + 1);
    if (c == std::string::npos) throw SourceError(path + ":" + std::to_string(number) + ": no state column");
    lost.push_back(line.compare(b + 1, c - b - 1, "lost") == 0);
  }
  return lost;
}

int cmd_eval(const std::vector<std::string>& args) {
  std::string gt_path, sequence, trajectory_path, format = "tum", gt_format, plot, lengths_text, frames_log;
  double max_gap_ms = 20.0;
  bool json = false;
  po::options_description o("vodom eval options");
  o.add_options()("help,h", "this help")("groundtruth", po::value(&gt_path), "ground truth trajectory file")(
      "sequence", po::value(&sequence), "take the ground truth from this sequence instead")(
      "trajectory", po::value(&trajectory_path)->required(), "estimated trajectory file")(
      "format", po::value(&format), "format of the files: tum (default) or kitti")(
      "groundtruth-format", po::value(&gt_format), "format of the ground truth file if it differs")(
      "lengths", po::value(&lengths_text), "segment lengths in metres, e.g. 1,2,4 (default: by path length)")(
      "max-gap-ms", po::value(&max_gap_ms), "largest time gap for ground truth interpolation (default 20)")(
      "json", po::bool_switch(&json), "print one JSON object")("plot", po::value(&plot),
                                                               "write a PNG of both trajectories")(
      "frames", po::value(&frames_log), "the frame log of `vodom run --log`: the plot marks the lost frames");
  parse(args, o,
        "vodom eval --groundtruth FILE --trajectory FILE [--format tum|kitti] [--json] [--plot OUT.png [--frames FRAMES.csv]]");
  if (gt_path.empty() == sequence.empty())
    throw UsageError("give exactly one of --groundtruth and --sequence");
  TrajectoryFormat fmt, gt_fmt;
  try {
    fmt = parse_trajectory_format(format);
    gt_fmt = gt_format.empty() ? fmt : parse_trajectory_format(gt_format);
  } catch (const std::invalid_argument& e) {
    throw UsageError(e.what());
  }
  const Trajectory estimate = load_trajectory(trajectory_path, fmt);
  Trajectory gt;
  bool by_index = fmt == TrajectoryFormat::kitti || gt_fmt == TrajectoryFormat::kitti;
  if (!sequence.empty()) {
    auto source = open_sequence(sequence);
    const auto t = source->groundtruth();
    if (!t) throw SourceError(sequence + ": the sequence has no ground truth");
    gt = *t;
    by_index = fmt == TrajectoryFormat::kitti;
  } else {
    gt = load_trajectory(gt_path, gt_fmt);
  }
  if (estimate.empty()) throw TrajectoryError(trajectory_path + ": no poses");
  if (gt.empty()) throw TrajectoryError("ground truth: no poses");
  const Association a = associate(gt, estimate, by_index, max_gap_ms);
  if (a.groundtruth.size() < 2) {
    throw TrajectoryError("fewer than 2 poses of the trajectory have ground truth (time stamps disagree?)");
  }
  const Evaluation ev = evaluate(a.groundtruth, a.estimate, parse_lengths(lengths_text), stillness_of(a));
  if (json) {
    nlohmann::json j = to_json(ev);
    j["unmatched"] = a.dropped;
    std::cout << j.dump() << "\n";
  } else {
    if (a.dropped > 0) std::printf("%d poses without ground truth were left out\n", a.dropped);
    print_evaluation(std::cout, ev);
  }
  if (!plot.empty()) {
    std::vector<bool> lost;
    if (!frames_log.empty()) {
      lost = lost_frames(frames_log);
      if (lost.size() != estimate.size() || a.dropped > 0) {
        throw UsageError(frames_log + ": " + std::to_string(lost.size()) + " frames for " +
                         std::to_string(estimate.size()) + " poses" +
                         (a.dropped > 0 ? " (" + std::to_string(a.dropped) + " without ground truth)" : "") +
                         ": not the log of this trajectory");
      }
    }
    plot_trajectories(plot, a.groundtruth, a.estimate,
                      std::filesystem::path(trajectory_path).filename().string(), lost, ev.stations);
    if (!json) std::printf("plot written to %s\n", plot.c_str());
  }
  return 0;
}

// Chessboard pairs of a folder: left/ and right/ with matching names, or
// leftNN.* and rightNN.* side by side (as OpenCV's samples are).
std::vector<std::pair<std::string, std::string>> chessboard_pairs(const std::string& dir) {
  namespace fs = std::filesystem;
  auto images = [](const fs::path& folder, const std::string& prefix) {
    std::map<std::string, std::string> out;
    std::error_code ec;
    for (const auto& e : fs::directory_iterator(folder, ec)) {
      if (!e.is_regular_file()) continue;
      const std::string stem = e.path().stem().string();
      std::string ext = e.path().extension().string();
      for (auto& ch : ext) ch = static_cast<char>(std::tolower(static_cast<unsigned char>(ch)));
      if (ext != ".png" && ext != ".jpg" && ext != ".jpeg" && ext != ".pgm" && ext != ".bmp" &&
          ext != ".tif" && ext != ".tiff") {
        continue;
      }
      if (stem.rfind(prefix, 0) == 0) out[stem.substr(prefix.size())] = e.path().string();
    }
    return out;
  };
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) throw SourceError(dir + ": folder not found");
  const bool sub =
      fs::is_directory(fs::path(dir) / "left", ec) && fs::is_directory(fs::path(dir) / "right", ec);
  const auto left = sub ? images(fs::path(dir) / "left", "") : images(dir, "left");
  const auto right = sub ? images(fs::path(dir) / "right", "") : images(dir, "right");
  std::vector<std::pair<std::string, std::string>> pairs;
  for (const auto& [key, path] : left) {
    const auto r = right.find(key);
    if (r != right.end()) {
      pairs.emplace_back(path, r->second);
    } else {
      std::cerr << "warning: " << path << " has no right image, skipped\n";
    }
  }
  if (pairs.empty()) {
    throw SourceError(
        dir + ": no image pairs (expected left/ and right/ with matching names, or leftNN / rightNN files)");
  }
  return pairs;
}

// The first used pair rectified side by side, with lines every 32 rows.
void write_rectified_preview(const std::string& path, const StereoCalibration& c, const cv::Mat& left,
                             const cv::Mat& right) {
  const RectificationMaps maps = make_rectification_maps(c, left.size());
  cv::Mat l = rectify_left(maps, to_grey8(left)), r = rectify_right(maps, to_grey8(right));
  cv::Mat both;
  cv::hconcat(l, r, both);
  cv::cvtColor(both, both, cv::COLOR_GRAY2BGR);
  for (int y = 16; y < both.rows; y += 32) cv::line(both, {0, y}, {both.cols - 1, y}, {0, 200, 0}, 1);
  if (!cv::imwrite(path, both)) throw std::runtime_error(path + ": cannot write the preview");
}

// Live capture for calibration: a pair is taken when the board has been seen
// still by both cameras for a few frames and differs from every pair taken.
std::vector<ChessboardView> capture_views(FrameSource& source, cv::Size inner, int wanted,
                                          const std::string& save_dir, cv::Size& size,
                                          std::vector<std::pair<cv::Mat, cv::Mat>>& images) {
  std::vector<ChessboardView> views;
  std::vector<cv::Point2f> previous;
  int still = 0;
  const int kCells = 4;
  std::vector<bool> covered(kCells * kCells, false);
  while (static_cast<int>(views.size()) < wanted) {
    std::optional<StereoFrame> frame = source.next();
    if (!frame) break;
    size = frame->left.size();
    const auto l = find_chessboard(frame->left, inner);
    const auto r = l ? find_chessboard(frame->right, inner) : std::nullopt;
    if (!l || !r) {
      still = 0;
      previous.clear();
      continue;
    }
    double motion = 1e9;
    if (previous.size() == l->size()) {
      motion = 0;
      for (std::size_t i = 0; i < l->size(); ++i) motion += cv::norm((*l)[i] - previous[i]);
      motion /= static_cast<double>(l->size());
    }
    previous = *l;
    still = motion < 0.5 ? still + 1 : 0;
    if (still < 4) continue;
    const double diag = std::hypot(size.width, size.height);
    bool novel = true;
    for (const ChessboardView& v : views) {
      double d = 0;
      for (std::size_t i = 0; i < l->size(); ++i) d += cv::norm((*l)[i] - v.left[i]);
      if (d / static_cast<double>(l->size()) < 0.05 * diag) novel = false;
    }
    if (!novel) continue;
    ChessboardView v;
    v.name = "live" + std::to_string(views.size() + 1);
    v.left = *l;
    v.right = *r;
    for (const cv::Point2f& p : v.left) {
      const int cx = std::clamp(static_cast<int>(p.x * kCells / size.width), 0, kCells - 1);
      const int cy = std::clamp(static_cast<int>(p.y * kCells / size.height), 0, kCells - 1);
      covered[static_cast<std::size_t>(cy * kCells + cx)] = true;
    }
    views.push_back(v);
    images.emplace_back(frame->left, frame->right);
    if (!save_dir.empty()) {
      std::filesystem::create_directories(save_dir);
      char name[64];
      std::snprintf(name, sizeof name, "/left%02zu.png", views.size());
      cv::imwrite(save_dir + name, frame->left);
      std::snprintf(name, sizeof name, "/right%02zu.png", views.size());
      cv::imwrite(save_dir + name, frame->right);
    }
    std::printf("view %2zu taken at frame %lld: coverage %d of %d image cells%s\n", views.size(),
                static_cast<long long>(frame->index),
                static_cast<int>(std::count(covered.begin(), covered.end(), true)), kCells * kCells,
                views.size() < 8 ? " (keep moving the board: tilt it, reach the corners)" : "");
    std::fflush(stdout);
    still = 0;
  }
  return views;
}

int cmd_calibrate(const std::vector<std::string>& args) {
  std::string images, source_spec, board = "9x6", out, preview, units = "mm", save_dir, size_text = "640x512";
  double square_mm = 0;
  int wanted = 15;
  po::options_description o("vodom calibrate options");
  o.add_options()("help,h", "this help")(
      "images", po::value(&images), "folder of chessboard pairs (left/ right/, or leftNN/rightNN files)")(
      "source", po::value(&source_spec),
      "capture live from a source (v4l2, a sequence, synthetic:chessboard)")(
      "views", po::value(&wanted), "live: pairs to take (default 15)")(
      "save", po::value(&save_dir), "live: also save the pairs taken into this folder")(
      "size", po::value(&size_text), "image size for synthetic:SCENARIO (default 640x512)")(
      "board", po::value(&board), "inner corners, columns x rows (default 9x6)")(
      "square", po::value(&square_mm)->required(), "side of one square in millimetres")(
      "out", po::value(&out)->required(), "stereoCalibration.yml to write")(
      "units", po::value(&units), "lengths in the file: mm (default, as the thesis) or m")(
      "preview", po::value(&preview), "write a PNG of a rectified pair with row lines");
  parse(args, o,
        "vodom calibrate (--images DIR | --source SPEC) --board 9x6 --square MM --out stereoCalibration.yml");
  int cols = 0, rows = 0;
  char x = 0;
  if (std::sscanf(board.c_str(), "%d%c%d", &cols, &x, &rows) != 3 || x != 'x' || cols < 2 || rows < 2) {
    throw UsageError("--board should be COLSxROWS inner corners, e.g. 9x6");
  }
  if (!(square_mm > 0)) throw UsageError("--square must be positive (millimetres)");
  if (units != "mm" && units != "m") throw UsageError("--units should be mm or m");
  if (images.empty() == source_spec.empty()) throw UsageError("give exactly one of --images and --source");
  if (wanted < 3) throw UsageError("--views must be at least 3");

  std::vector<ChessboardView> views;
  std::vector<std::pair<cv::Mat, cv::Mat>> preview_pairs;  // the first usable pair, for the preview
  cv::Size size;
  if (!source_spec.empty()) {
    std::unique_ptr<FrameSource> source = open_source_spec(source_spec, parse_size(size_text));
    std::printf("capturing from %s: hold the board still in varied poses\n", source->describe().c_str());
    views = capture_views(*source, {cols, rows}, wanted, save_dir, size, preview_pairs);
    if (views.empty())
      throw SourceError(source_spec + ": the " + board + " board was never seen still by both cameras");
  } else {
    const auto pairs = chessboard_pairs(images);
    for (const auto& [lp, rp] : pairs) {
      const cv::Mat l = cv::imread(lp, cv::IMREAD_UNCHANGED), r = cv::imread(rp, cv::IMREAD_UNCHANGED);
      if (l.empty() || r.empty()) throw SourceError((l.empty() ? lp : rp) + ": cannot read the image");
      if (size.area() == 0) size = l.size();
      if (l.size() != size || r.size() != size) {
        throw SourceError((l.size() != size ? lp : rp) + ": image size " + std::to_string(l.cols) + "x" +
                          std::to_string(l.rows) + " differs from the first image's " +
                          std::to_string(size.width) + "x" + std::to_string(size.height));
      }
      ChessboardView v;
      v.name = std::filesystem::path(lp).filename().string();
      if (auto c = find_chessboard(l, {cols, rows})) v.left = *c;
      if (auto c = find_chessboard(r, {cols, rows})) v.right = *c;
      const bool both = !v.left.empty() && !v.right.empty();
      std::printf("%-28s board %s\n", v.name.c_str(),
                  both                                ? "found in both"
                  : v.left.empty() && v.right.empty() ? "not found"
                  : v.left.empty()                    ? "not found in the left image"
                                                      : "not found in the right image");
      if (both && preview_pairs.empty()) preview_pairs.emplace_back(l, r);
      views.push_back(std::move(v));
    }
    if (preview_pairs.empty())
      throw SourceError(images + ": the " + board + " board was not found in any pair");
  }

  CalibrateParams params;
  params.inner = {cols, rows};
  params.square_m = square_mm * 1e-3;
  const CalibrateResult result = calibrate_stereo(views, size, params);
  for (const std::string& m : result.messages) std::printf("%s\n", m.c_str());
  if (!result.ok) throw SourceError(result.error);
  std::printf("\nper-view reprojection error (px):\n");
  for (const ViewError& v : result.views) {
    if (v.left_px > 0 || v.right_px > 0) {
      std::printf("  %-26s left %.3f  right %.3f%s\n", v.name.c_str(), v.left_px, v.right_px,
                  v.excluded ? "  (excluded)" : "");
    }
  }
  const StereoCalibration& c = result.calibration;
  std::printf("\nviews used            %d of %zu\n", result.used_views, views.size());
  std::printf("stereo RMS            %.3f px\n", result.rms_px);
  std::printf("baseline              %.2f mm\n", 1e3 * cv::norm(*c.T));
  std::printf("focal length          left %.1f px, right %.1f px\n", c.K_left(0, 0), c.K_right(0, 0));
  std::printf("field of view         %.1f deg horizontal (rectified)\n", c.hfov_deg());
  std::printf("rectified rows        mean |y_left - y_right| = %.3f px\n", result.rectified_row_error_px);
  save_stereo_calibration(out, c, units == "mm" ? LengthUnit::mm : LengthUnit::m);
  std::printf("written to %s (%s)\n", out.c_str(), units.c_str());
  if (!preview.empty()) {
    write_rectified_preview(preview, c, preview_pairs.front().first, preview_pairs.front().second);
    std::printf("rectified preview written to %s\n", preview.c_str());
  }
  return 0;
}

// Reads a raw stereo pair and rectifies it with `calibration`.
std::pair<cv::Mat, cv::Mat> rectified_pair(const StereoCalibration& calibration, const std::string& left_path,
                                           const std::string& right_path) {
  const cv::Mat left = cv::imread(left_path, cv::IMREAD_UNCHANGED),
                right = cv::imread(right_path, cv::IMREAD_UNCHANGED);
  if (left.empty()) throw SourceError(left_path + ": cannot read the image");
  if (right.empty()) throw SourceError(right_path + ": cannot read the image");
  if (left.size() != right.size()) throw SourceError(right_path + ": size differs from " + left_path);
  if (calibration.image_size.area() > 0 && left.size() != calibration.image_size) {
    throw SourceError(left_path + ": image size differs from the calibration's");
  }
  const RectificationMaps maps = make_rectification_maps(calibration, left.size());
  return {rectify_left(maps, to_grey8(left)), rectify_right(maps, to_grey8(right))};
}

int cmd_align(const std::vector<std::string>& args) {
  std::string calibration_path, left, right, points_path, cloud_path, seeds_path,
      out = "stereoAlign.yml", units = "m", file_units = "mm";
  double radius_mm = 0, min_area = 100;
  bool ordered = false;
  po::options_description o("vodom align options");
  o.add_options()("help,h", "this help")("calibration", po::value(&calibration_path)->required(),
                                         "stereoCalibration.yml of the rig")(
      "left", po::value(&left)->required(), "left image of the spheres")(
      "right", po::value(&right)->required(), "right image of the spheres")(
      "scanner-points", po::value(&points_path), "sphere centres in the scanner frame, one 'x y z' per line")(
      "scanner-cloud", po::value(&cloud_path), "the scan as a PLY cloud: vodom finds the spheres itself")(
      "scanner-units", po::value(&units), "units of the scanner files: m (default) or mm")(
      "radius", po::value(&radius_mm), "sphere radius in millimetres (needed with --scanner-cloud)")(
      "seeds", po::value(&seeds_path),
      "rough sphere centres in the scan ('x y z' per line) instead of a search")(
      "ordered", po::bool_switch(&ordered), "the scanner points are in the same order as the image spheres")(
      "min-area", po::value(&min_area), "smallest sphere image in pixels (default 100)")(
      "units", po::value(&file_units), "lengths in stereoAlign.yml: mm (default) or m")(
      "out", po::value(&out), "stereoAlign.yml to write");
  parse(args, o,
        "vodom align --calibration C.yml --left L --right R (--scanner-points F | --scanner-cloud F.ply "
        "--radius MM)");
  if (points_path.empty() == cloud_path.empty())
    throw UsageError("give exactly one of --scanner-points and --scanner-cloud");
  if (units != "m" && units != "mm") throw UsageError("--scanner-units should be m or mm");
  if (file_units != "m" && file_units != "mm") throw UsageError("--units should be m or mm");
  const double scale = units == "mm" ? 1e-3 : 1.0;

  const StereoCalibration calibration = load_stereo_calibration(calibration_path);
  const auto [left_rect, right_rect] = rectified_pair(calibration, left, right);
  const std::vector<Eigen::Vector3d> odometer =
      stereo_sphere_centres(left_rect, right_rect, calibration, min_area);
  std::printf("odometer side: %zu spheres seen by both cameras\n", odometer.size());

  std::vector<Eigen::Vector3d> scanner;
  if (!points_path.empty()) {
    for (const auto& p : load_point_list(points_path)) scanner.push_back(p * scale);
  } else {
    if (!(radius_mm > 0)) throw UsageError("--radius (mm) is needed to find spheres in a cloud");
    std::vector<Eigen::Vector3d> cloud;
    for (const auto& p : load_ply_points(cloud_path)) cloud.push_back(p * scale);
    const double r = radius_mm * 1e-3, tolerance = std::max(0.002, 0.05 * r);
    std::vector<SphereFit> fits;
    if (!seeds_path.empty()) {
      for (const auto& seed : load_point_list(seeds_path)) {
        const auto f = fit_sphere_near(cloud, seed * scale, r, tolerance);
        if (!f)
          throw SourceError(seeds_path + ": no sphere of radius " + std::to_string(radius_mm) +
                            " mm near seed " + std::to_string(seed.x()) + " " + std::to_string(seed.y()) +
                            " " + std::to_string(seed.z()));
        fits.push_back(*f);
      }
    } else {
      fits = find_spheres(cloud, r, tolerance, 50, 12);
    }
    for (const SphereFit& f : fits) {
      std::printf("  sphere in the scan at %.4f %.4f %.4f m: %d points, fit RMS %.2f mm\n", f.centre.x(),
                  f.centre.y(), f.centre.z(), f.inliers, 1e3 * f.rms_m);
      scanner.push_back(f.centre);
    }
  }
  std::printf("scanner side: %zu spheres\n", scanner.size());
  if (scanner.size() < 3 || odometer.size() < 3) {
    throw SourceError("at least 3 spheres are needed on each side (odometer " +
                      std::to_string(odometer.size()) + ", scanner " + std::to_string(scanner.size()) +
                      "): fewer points do not fix a rigid transform; place more spheres in view");
  }
  const Alignment a = align_point_sets(scanner, odometer, ordered);
  if (!a.ok) throw SourceError(a.error);

  double mean_z = 0;
  for (const auto& p : odometer) mean_z += p.z() / static_cast<double>(odometer.size());
  // Stereo depth precision at that distance for a tenth of a pixel of disparity.
  const double expected = mean_z * mean_z * 0.1 / (calibration.focal_px() * calibration.baseline_m());
  std::printf("\n  scanner sphere -> odometer sphere   residual\n");
  for (std::size_t i = 0; i < scanner.size(); ++i) {
    std::printf("  %2zu -> %2d                           %.2f mm\n", i + 1, a.match[i] + 1,
                1e3 * a.residuals_m[i]);
  }
  std::printf("residual RMS %.2f mm, standard deviation %.2f mm\n", 1e3 * a.rms_m, 1e3 * a.std_m);
  std::printf("stereo precision expected at %.2f m: %.2f mm (0.1 px of disparity): %s\n", mean_z,
              1e3 * expected,
              a.rms_m < 3 * expected ? "the fit agrees with it"
                                     : "the residual is larger: check the scan and the spheres");
  StereoAlignment alignment;
  alignment.T_odometer_scanner = a.T_to_from;
  alignment.T_scanner_odometer = a.T_to_from.inverse();
  save_stereo_alignment(out, alignment, file_units == "mm" ? LengthUnit::mm : LengthUnit::m);
  std::printf("written to %s\n", out.c_str());
  return 0;
}

int cmd_precision(const std::vector<std::string>& args) {
  std::string calibration_path, region_text;
  std::vector<std::string> images;
  po::options_description o("vodom precision options");
  o.add_options()("help,h", "this help")("calibration", po::value(&calibration_path)->required(),
                                         "stereoCalibration.yml of the rig")(
      "rect", po::value(&region_text)->required(), "X,Y,W,H: the panel in the rectified left image")(
      "images", po::value(&images)->multitoken()->required(),
      "LEFT RIGHT [LEFT RIGHT ...], one pair per distance");
  po::positional_options_description positional;
  positional.add("images", -1);
  po::variables_map vm;
  try {
    po::store(po::command_line_parser(args).options(o).positional(positional).run(), vm);
    if (vm.count("help")) {
      std::cout << "vodom precision --calibration C.yml --rect X,Y,W,H LEFT RIGHT [LEFT RIGHT ...]\n"
                << o << "\n";
      return 0;
    }
    po::notify(vm);
  } catch (const po::error& e) {
    throw UsageError(e.what());
  }
  if (images.size() % 2 != 0) throw UsageError("images come in LEFT RIGHT pairs");
  cv::Rect region;
  if (std::sscanf(region_text.c_str(), "%d,%d,%d,%d", &region.x, &region.y, &region.width, &region.height) !=
          4 ||
      region.width <= 0 || region.height <= 0) {
    throw UsageError("--rect should be X,Y,W,H in pixels");
  }
  const StereoCalibration calibration = load_stereo_calibration(calibration_path);
  std::vector<std::pair<double, double>> samples;
  std::printf("%-28s %7s %9s %12s %10s\n", "pair", "points", "depth_m", "mean|d|_mm", "sigma_mm");
  for (std::size_t i = 0; i < images.size(); i += 2) {
    const auto [l, r] = rectified_pair(calibration, images[i], images[i + 1]);
    const auto p = panel_precision(l, r, calibration, region);
    if (!p) {
      std::printf("%-28s too few points on the panel\n", std::filesystem::path(images[i]).filename().c_str());
      continue;
    }
    std::printf("%-28s %7d %9.3f %12.3f %10.3f\n", std::filesystem::path(images[i]).filename().c_str(),
                p->points, p->mean_depth_m, 1e3 * p->mean_abs_m, 1e3 * p->std_m);
    samples.emplace_back(p->mean_depth_m, p->std_m);
  }
  if (samples.size() >= 2) {
    const double a = fit_depth_squared(samples);
    std::printf(
        "\nsigma(z) = a z^2 with a = %.4g /m (disparity precision %.3f px for f = %.1f px, b = %.1f mm)\n", a,
        a * calibration.focal_px() * calibration.baseline_m(), calibration.focal_px(),
        1e3 * calibration.baseline_m());
    std::printf("predicted:");
    for (double z : {1.0, 2.0, 3.0, 5.0, 7.0, 9.0}) std::printf("  %g m: %.2f mm", z, 1e3 * a * z * z);
    std::printf("\n");
  }
  return samples.empty() ? 1 : 0;
}

int cmd_cameras(const std::vector<std::string>& args) {
  po::options_description o("vodom cameras options");
  o.add_options()("help,h", "this help");
  parse(args, o, "vodom cameras");
  auto directory = usb_camera_directory();
  std::cout << camera_report(system_io(), *directory);
  return 0;
}

volatile std::sig_atomic_t g_stop_recording = 0;

int cmd_record(const std::vector<std::string>& args) {
  std::string out, left, right, calibration, size = "1280x1024";
  double fps = 60, seconds = 10, exposure_us = 0, tolerance_ms = 0;
  int frames = 0, gain = -1;
  bool flip = false;
  po::options_description o("vodom record options");
  o.add_options()("help,h", "this help")("out", po::value(&out)->required(),
                                         "output folder (a vodom sequence)")(
      "left", po::value(&left)->required(), "left camera: serial, VID:PID:SERIAL or /dev/v4l/by-id path")(
      "right", po::value(&right)->required(), "right camera, the same way")(
      "calibration", po::value(&calibration)->required(), "stereoCalibration.yml of the rig (copied in)")(
      "size", po::value(&size), "image size (default 1280x1024)")(
      "fps", po::value(&fps), "frame rate (default 60)")("seconds", po::value(&seconds),
                                                         "record this long (default 10)")(
      "frames", po::value(&frames), "or this many stereo pairs")("exposure-us", po::value(&exposure_us),
                                                                 "manual exposure in microseconds")(
      "gain", po::value(&gain), "manual gain")("flip", po::bool_switch(&flip),
                                               "rotate the images by 180 degrees")(
      "tolerance-ms", po::value(&tolerance_ms), "pairing tolerance (default half a frame period)");
  parse(args, o,
        "vodom record --out DIR --left CAM --right CAM --calibration C.yml [--seconds S | --frames N]");
  StereoCameraOptions options;
  options.calibration = load_stereo_calibration(calibration);
  CameraSettings settings;
  settings.size = parse_size(size);
  settings.fps = fps;
  if (exposure_us > 0) settings.exposure_us = exposure_us;
  if (gain >= 0) settings.gain = gain;
  settings.flip = flip;
  try {
    options.left = {"left", parse_camera_selector(left), settings};
    options.right = {"right", parse_camera_selector(right), settings};
  } catch (const std::invalid_argument& e) {
    throw UsageError(e.what());
  }
  options.tolerance_ns = static_cast<std::int64_t>(tolerance_ms * 1e6);
  auto source = StereoCameraSource::open(options);
  print_warnings(*source);
  if (!source->cameras_ok()) throw SourceError("both cameras are needed to record: " + source->summary());

  SequenceWriter writer(out);
  std::signal(SIGINT, [](int) { g_stop_recording = 1; });
  std::signal(SIGTERM, [](int) { g_stop_recording = 1; });
  const bool tty = isatty(STDERR_FILENO);
  const auto start = std::chrono::steady_clock::now();
  auto elapsed = [&] {
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  };
  int gaps = 0;
  while (!g_stop_recording && (frames > 0 ? writer.frames() < frames : elapsed() < seconds)) {
    const auto frame = source->next();
    print_warnings(*source);
    if (!frame) continue;
    gaps += frame->discontinuity && writer.frames() > 0;
    writer.write(*frame);
    if (tty) std::fprintf(stderr, "\rrecording: %d pairs, %.1f s", writer.frames(), elapsed());
  }
  if (tty) std::fprintf(stderr, "\n");
  writer.finish(options.calibration);
  std::printf("wrote %s: %d stereo pairs in %.1f s (%.1f pairs/s)%s\n%s\n", out.c_str(), writer.frames(),
              elapsed(), writer.frames() / std::max(1e-9, elapsed()),
              gaps ? (", " + std::to_string(gaps) + " gaps where a camera was missing").c_str() : "",
              source->summary().c_str());
  return writer.frames() > 0 ? 0 : 1;
}

// `vodom bench --graph N`: one closure's pose graph work (bench_pose_graph).
int bench_graph(int keyframes, const std::string& shape, int rounds, bool json) {
  GraphFigures f;
  try {
    f = bench_pose_graph(keyframes, shape, rounds);
  } catch (const std::invalid_argument& e) {
    throw UsageError(std::string("--graph: ") + e.what());
  }
  if (json) {
    std::printf("%s\n", graph_json(f).dump().c_str());
    return 0;
  }
  std::printf(
      "pose graph, %s: %d keyframes, %d edges of which %d closures; the work of one closure (solve, then every\n"
      "keyframe's covariance), %d rounds, the median shown; one thread\n\n",
      f.shape.c_str(), f.keyframes, f.edges, f.closures, rounds);
  std::printf("%-28s %10.1f ms (%d iterations)\n", "solve", f.solve_ms, f.iterations);
  std::printf("%-28s %10.1f ms\n", "covariances", f.covariances_ms);
  std::printf("%-28s %10.1f mm before, %.1f mm after\n", "largest error from the truth", f.error_before_mm,
              f.error_after_mm);
  std::printf("%-28s %10.1f mm before, %.1f mm after\n", "the closures' largest misfit", f.closed_before_mm,
              f.closed_after_mm);
  std::printf("%-28s %10.1f mm\n", "largest position sigma", f.sigma_far_mm);
  return 0;
}

int cmd_bench(const std::vector<std::string>& args) {
  std::string sequence, scenario = "line", size = "1280x1024", profiles_text = "seed,default";
  int frames = 150, rounds = 3, threads = 0, graph = 0;
  std::string graph_shape = "day";
  bool json = false;
  po::options_description o("vodom bench options");
  o.add_options()("help,h", "this help")(
      "sequence", po::value(&sequence),
      "a recorded sequence folder (vodom, KITTI, EuRoC) instead of a rendered one")(
      "scenario", po::value(&scenario), "synthetic scenario to render (default line)")(
      "size", po::value(&size), "rendered image size (default 1280x1024)")(
      "frames", po::value(&frames), "frames to run: the first N of the sequence (default 150)")(
      "profile", po::value(&profiles_text), "profiles, comma separated (default seed,default)")(
      "rounds", po::value(&rounds),
      "runs of every profile, taking turns; the median is reported (default 3)")(
      "threads", po::value(&threads),
      "threads per frame, as vodomd's `threads` (default 0: one per core)")(
      "graph", po::value(&graph),
      "instead of frames: the pose graph a loop closure solves on a map of N keyframes")(
      "graph-shape", po::value(&graph_shape),
      "day (back at the first station every 100 m, default) or laps (one room round and round)")(
      "json", po::bool_switch(&json), "print one JSON line");
  const po::variables_map vm =
      parse(args, o,
            "vodom bench [--sequence DIR | --scenario NAME] [--profile seed,default] [--frames N] [--rounds N] "
            "[--threads N] [--json]\n       vodom bench --graph N [--graph-shape day|laps] [--rounds N] [--json]");
  // The graph's bench runs no frames: an option of theirs beside it would be ignored.
  for (const char* frames_only : {"sequence", "scenario", "size", "frames", "profile", "threads"}) {
    if (graph != 0 && vm.count(frames_only))
      throw UsageError(std::string("--graph runs no frames: --") + frames_only + " does not go with it");
  }
  if (graph == 0 && vm.count("graph-shape")) throw UsageError("--graph-shape goes with --graph N");
  if (frames < 2) throw UsageError("--frames must be at least 2");
  if (threads < 0) throw UsageError("--threads must be 0 or more");
  cv::setNumThreads(threads > 0 ? threads : -1);  // -1: OpenCV's default, one per core
  if (rounds < 1) throw UsageError("--rounds must be at least 1");
  if (graph != 0) return bench_graph(graph, graph_shape, rounds, json);
  std::vector<std::string> profiles;
  for (std::size_t pos = 0; pos <= profiles_text.size();) {
    const std::size_t comma = std::min(profiles_text.find(',', pos), profiles_text.size());
    if (comma > pos) profiles.push_back(profiles_text.substr(pos, comma - pos));
    pos = comma + 1;
  }
  try {
    for (const std::string& p : profiles) profile_named(p);
  } catch (const std::invalid_argument& e) {
    throw UsageError(e.what());
  }
  if (profiles.empty()) throw UsageError("--profile names no profile");

  // Every frame is decoded (or rendered) before any profile runs.
  const bool tty = isatty(STDERR_FILENO);
  std::unique_ptr<FrameSource> source;
  // A rendered sequence is rendered in a child process into a folder of its
  // own and read back (see render_in_child); the folder goes with the bench.
  struct RemoveOnExit {
    std::filesystem::path path;
    ~RemoveOnExit() {
      std::error_code ignored;
      if (!path.empty()) std::filesystem::remove_all(path, ignored);
    }
  } rendered;
  if (!sequence.empty()) {
    source = open_source_spec(sequence, parse_size(size));
  } else {
    synth::SynthOptions options;
    options.scenario = scenario;
    options.rig.size = parse_size(size);
    int scenario_frames = 0;
    try {
      scenario_frames = synth::make_scenario(scenario).default_frames;
    } catch (const std::invalid_argument& e) {
      throw UsageError(e.what());
    }
    const int render_frames = std::min(frames, scenario_frames);
    std::string folder = (std::filesystem::temp_directory_path() / "vodom-bench.XXXXXX").string();
    if (mkdtemp(folder.data()) == nullptr) {
      throw SourceError(folder + ": cannot create a folder for the rendered frames: " + std::strerror(errno));
    }
    rendered.path = folder;
    if (tty) std::fprintf(stderr, "rendering %d frames of %s...\n", render_frames, scenario.c_str());
    try {
      render_in_child(options, rendered.path.string(), render_frames);
    } catch (const std::runtime_error& e) {
      throw SourceError(e.what());
    }
    source = open_sequence(rendered.path.string());
  }
  std::vector<StereoFrame> loaded;
  while (static_cast<int>(loaded.size()) < frames) {
    auto frame = source->next();
    if (!frame) break;
    loaded.push_back(std::move(*frame));
    if (tty) std::fprintf(stderr, "\rpreparing frames: %zu/%d", loaded.size(), frames);
  }
  if (tty) std::fprintf(stderr, "\n");
  print_warnings(*source);
  if (loaded.size() < 2) throw SourceError(source->describe() + ": fewer than 2 frames");
  const cv::Size image_size = loaded.front().left.size();
  const std::vector<ProfileFigures> figures = bench_profiles(loaded, source->calibration(), profiles, rounds);
  if (json) {
    std::printf("%s\n", bench_json(figures, image_size).dump().c_str());
    return 0;
  }
  std::printf(
      "%s\n%zu frames %dx%d; odometry only (decoding and rendering excluded), one process per profile and\n"
      "round, %d rounds taking turns, the median round shown; %d threads; the first frame (rectification\n"
      "maps and working buffers) is left out of the figures\n\n",
      source->describe().c_str(), loaded.size(), image_size.width, image_size.height, rounds,
      cv::getNumThreads());
  std::printf("%-10s %9s %9s %9s %9s %10s %9s %9s %6s %14s\n", "profile", "fps", "p50_ms", "p99_ms", "max_ms",
              "first_ms", "rss_mb", "features", "lost", "map");
  for (const ProfileFigures& f : figures) {
    std::printf("%-10s %9.1f %9.2f %9.2f %9.2f %10.1f %9.1f %9.1f %6d %5d kf %4.1f MB\n", f.profile.c_str(), f.fps,
                f.p50_ms, f.p99_ms, f.max_ms, f.first_frame_ms, f.peak_rss_mb, f.features, f.lost, f.map_keyframes,
                f.map_mb);
  }
  std::printf("\nby what a frame did (p50 / p99 / max, ms):\n");
  for (const ProfileFigures& f : figures) {
    auto share = [](const char* what, const ProfileFigures::Share& s) {
      std::printf("  %-28s %5d frames %9.2f %9.2f %9.2f\n", what, s.frames, s.p50_ms, s.p99_ms, s.max_ms);
    };
    std::printf("%s\n", f.profile.c_str());
    share("made a keyframe", f.keyframe);
    share("  of which closed a loop", f.closure);
    share("made none", f.other);
    share("every frame, to its pose", f.to_pose);
  }
  std::printf("\nfps by round:");
  for (const ProfileFigures& f : figures) {
    std::printf("  %s", f.profile.c_str());
    for (const double fps : f.fps_rounds) std::printf(" %.1f", fps);
  }
  std::printf("\n");
  const nlohmann::ordered_json j = bench_json(figures, image_size);
  if (!j["ratio"].is_null()) {
    std::printf("ratio default/seed: %.2fx (the median of the rounds' ratios)\n", j["ratio"].get<double>());
  }
  std::printf("rss_mb: peak resident memory of the odometer beyond the frames held for the run\n");
  return 0;
}

// Every subcommand, with its synopsis: what `vodom --help` lists and how
// main() dispatches (docs/cli.md).
// `vodom register` is vodom-register beside this program: Open3D stays out
// of vodom and of the box's package (docs/architecture.md, "register/").
int cmd_register(const std::vector<std::string>& args) {
  std::error_code ec;
  const std::filesystem::path self = std::filesystem::read_symlink("/proc/self/exe", ec);
  const std::filesystem::path program = (ec ? std::filesystem::path("vodom-register") : self.parent_path() / "vodom-register");
  std::vector<std::string> words = {program.string()};
  words.insert(words.end(), args.begin(), args.end());
  std::vector<char*> argv;
  for (std::string& w : words) argv.push_back(w.data());
  argv.push_back(nullptr);
  ::execv(program.c_str(), argv.data());
  throw std::runtime_error("cannot run " + program.string() + ": " + std::strerror(errno) +
                           " (vodom register is the program vodom-register, built beside vodom with Open3D; "
                           "the box's package leaves it out)");
}

struct Subcommand {
  const char* name;
  const char* synopsis;
  std::function<int(const std::vector<std::string>&)> run;
};

const std::vector<Subcommand>& subcommands() {
  auto client = [](const char* name) {
    return [name](const std::vector<std::string>& args) { return client_command(name, args); };
  };
  static const std::vector<Subcommand> all = {
      {"synth", "--scenario NAME --out DIR [--size WxH] [--frames N] [--seed N] [--scans]", cmd_synth},
      {"run", "--sequence DIR [--profile default|seed] [--trajectory OUT] [--format tum|kitti]", cmd_run},
      {"eval", "--groundtruth FILE --trajectory FILE [--format tum|kitti] [--json] [--plot OUT.png [--frames FRAMES.csv]]", cmd_eval},
      {"bench", "[--sequence DIR | --scenario NAME] [--profile seed,default] [--frames N] [--rounds N] [--threads N] [--json] | --graph N",
       cmd_bench},
      {"cameras", "(the connected cameras: serial, node, formats, controls)", cmd_cameras},
      {"record", "--out DIR --left CAM --right CAM --calibration C.yml [--seconds S | --frames N]", cmd_record},
      {"calibrate",
       "(--images DIR | --source SPEC) --board 9x6 --square MM --out stereoCalibration.yml [--preview PNG]",
       cmd_calibrate},
      {"align",
       "--calibration C.yml --left L --right R (--scanner-points F | --scanner-cloud F.ply --radius MM) "
       "[--out stereoAlign.yml]",
       cmd_align},
      {"precision", "--calibration C.yml --rect X,Y,W,H LEFT RIGHT [LEFT RIGHT ...]", cmd_precision},
      {"register",
       "(--scans DIR | F.ply...) (--poses ScannerPose.txt|TUM | --host H[:P]) [--out FILE] [--json] [--merged OUT.ply] "
       "[--fix N] [--truth TUM] [--compare] [--feedback H[:P]]",
       cmd_register},
      {"pose", "[--at SECONDS [--clock wall|monotonic|source]] [--host H] [--port P] [--unix PATH] [--json]   "
               "the current pose, or the pose at a time",
       client("pose")},
      {"watch", "[--rate HZ] ...   pose reports until interrupted", client("watch")},
      {"snapshot", "[LABEL] [--now] [--token T] ...   store the scanner pose once the rig stands still (--now: at once)",
       client("snapshot")},
      {"snapshots", "[--since N] [--text] ...   the stored snapshots (--text: ScannerPose.txt)",
       client("snapshots")},
      {"reset", "[--token T] ...   the current pose becomes the origin", client("reset")},
      {"set-origin", "X Y Z [YAW_DEG] | 16 NUMBERS [--token T] ...   the scanner's pose now in the site's coordinates",
       client("set-origin")},
      {"health", "...   cameras, pipeline, state, errors", client("health")},
      {"view", "--out F.jpg ...   the left image with the tracked features", client("view")},
      {"load", "--clients N --seconds S [--rate HZ] [--host H] [--port P]   round-trip latency under load",
       client("load")},
  };
  return all;
}

void print_help() {
  std::cout << "vodom: stereo visual odometry for indoor laser scanners\n\n";
  for (const Subcommand& c : subcommands()) std::cout << "  vodom " << c.name << " " << c.synopsis << "\n";
  std::cout << "\n'...' of the client commands: [--host H] [--port P] [--unix PATH] [--json] (talk to a running "
               "vodomd).\n'vodom COMMAND --help' lists a command's options.\n";
}

}  // namespace
}  // namespace vodom

int main(int argc, char** argv) {
  using namespace vodom;
  if (argc < 2 || std::string(argv[1]) == "--help" || std::string(argv[1]) == "-h" ||
      std::string(argv[1]) == "help") {
    print_help();
    return argc < 2 ? 2 : 0;
  }
  const std::string command = argv[1];
  const std::vector<std::string> args(argv + 2, argv + argc);
  const auto& all = subcommands();
  const auto it = std::find_if(all.begin(), all.end(), [&](const Subcommand& c) { return command == c.name; });
  if (it == all.end()) {
    std::cerr << "vodom: unknown command '" << command << "'\n";
    print_help();
    return 2;
  }
  try {
    return it->run(args);
  } catch (const UsageError& e) {
    std::cerr << "vodom " << command << ": " << e.what() << "\n";
    return 2;
  } catch (const std::exception& e) {
    std::cerr << "vodom " << command << ": error: " << e.what() << "\n";
    return 1;
  }
}
