// vodom-register (`vodom register`, docs/cli.md): laser scans registered
// from the odometer's scanner poses, the refined poses written in the
// format they were read in. A program of its own, so that vodomd and the
// box's package never load Open3D.
#include <unistd.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <utility>  // before Asio: Boost 1.74 with C++20 needs it (std::exchange)
#include <boost/asio.hpp>
#include <boost/program_options.hpp>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <map>
#include <nlohmann/json.hpp>
#include <random>
#include <sstream>
#include <thread>

#include "drivers/point_files.h"
#include "drivers/trajectory_file.h"
#include "register/registration.h"

namespace po = boost::program_options;
namespace fs = std::filesystem;
using nlohmann::json;

namespace vodom {
namespace {

struct UsageError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

constexpr double kPi = 3.14159265358979323846;

double angle_deg(const Eigen::Matrix3d& R) { return Eigen::AngleAxisd(R).angle() * 180.0 / kPi; }

// The scans: the PLY files of a folder in name order, or the files given.
std::vector<fs::path> scan_files(const std::string& dir, const std::vector<std::string>& files) {
  std::vector<fs::path> out;
  if (!dir.empty()) {
    std::error_code ec;
    if (!fs::is_directory(dir, ec)) throw UsageError("--scans " + dir + ": not a folder");
    for (const auto& e : fs::directory_iterator(dir))
      if (e.is_regular_file() && e.path().extension() == ".ply") out.push_back(e.path());
    std::sort(out.begin(), out.end());
    if (out.empty()) throw UsageError("--scans " + dir + ": no .ply file in it");
  }
  for (const std::string& f : files) out.emplace_back(f);
  if (out.empty()) throw UsageError("no scans: give --scans DIR or the PLY files");
  return out;
}

// The number a scan's file name ends in ("007.ply", "hall_12.ply"), if any.
std::optional<long long> number_of(const fs::path& p) {
  const std::string stem = p.stem().string();
  std::size_t start = stem.size();
  while (start > 0 && std::isdigit(static_cast<unsigned char>(stem[start - 1]))) --start;
  if (start == stem.size() || stem.size() - start > 15) return std::nullopt;
  return std::stoll(stem.substr(start));
}

// The poses as read: ScannerPose.txt blocks or TUM lines, in file order.
struct PoseFile {
  bool scanner_pose = false;
  std::vector<NumberedPose> numbered;  // ScannerPose.txt
  Trajectory stamped;                  // TUM
  std::size_t size() const { return scanner_pose ? numbered.size() : stamped.size(); }
  const Pose& pose(std::size_t i) const { return scanner_pose ? numbered[i].T : stamped[i].T; }
};

// Which pose is whose scan: by the number in the file name when the poses
// are ScannerPose.txt and every scan's name ends in a number, else in order.
std::vector<std::optional<std::size_t>> match(const std::vector<fs::path>& scans, const PoseFile& poses,
                                              bool& by_number) {
  std::vector<std::optional<std::size_t>> out(scans.size());
  by_number = poses.scanner_pose &&
              std::all_of(scans.begin(), scans.end(), [](const fs::path& p) { return number_of(p).has_value(); });
  if (by_number) {
    std::map<long long, std::size_t> index;
    for (std::size_t i = 0; i < poses.numbered.size(); ++i) index[poses.numbered[i].scan] = i;
    for (std::size_t i = 0; i < scans.size(); ++i) {
      const auto it = index.find(*number_of(scans[i]));
      if (it != index.end()) out[i] = it->second;
    }
  } else {
    for (std::size_t i = 0; i < scans.size() && i < poses.size(); ++i) out[i] = i;
  }
  return out;
}

// Written beside and renamed over, so that a failed write keeps what was there.
void write_text(const std::string& path, const std::string& text) {
  const std::string temporary = path + ".part";
  {
    std::ofstream out(temporary, std::ios::trunc);
    out << text;
    out.close();
    if (!out) {
      std::remove(temporary.c_str());
      throw std::runtime_error(path + ": cannot be written");
    }
  }
  if (std::rename(temporary.c_str(), path.c_str()) != 0) {
    std::remove(temporary.c_str());
    throw std::runtime_error(path + ": cannot be replaced");
  }
}

json pose_json(const Pose& T) {
  json rows = json::array();
  for (int r = 0; r < 4; ++r) rows.push_back({T.matrix()(r, 0), T.matrix()(r, 1), T.matrix()(r, 2), T.matrix()(r, 3)});
  return rows;
}

// A start `metres` and `degrees` away from T in a direction drawn from rng.
Pose perturbed(const Pose& T, double metres, double degrees, std::mt19937& rng) {
  std::normal_distribution<double> g;
  Eigen::Vector3d t(g(rng), g(rng), g(rng)), w(g(rng), g(rng), g(rng));
  Pose D = Pose::Identity();
  D.linear() = Eigen::AngleAxisd(degrees * kPi / 180.0, w.normalized()).toRotationMatrix();
  D.translation() = metres * t.normalized();
  return T * D;
}

// A line connection to a running vodomd (docs/api.md): its banner read,
// then one request and its reply at a time.
class Vodomd {
 public:
  explicit Vodomd(const std::string& address) : socket_(io_) {
    std::string host = address;
    int port = 7460;
    if (const auto colon = address.rfind(':'); colon != std::string::npos) {
      host = address.substr(0, colon);
      try {
        port = std::stoi(address.substr(colon + 1));
      } catch (const std::exception&) {
        throw UsageError(address + ": expected HOST or HOST:PORT");
      }
    }
    name_ = host + ":" + std::to_string(port);
    boost::system::error_code ec;
    boost::asio::connect(socket_, boost::asio::ip::tcp::resolver(io_).resolve(host, std::to_string(port), ec), ec);
    if (ec) throw std::runtime_error("cannot connect to vodomd at " + name_ + ": " + ec.message());
    read_line();  // the banner
  }
  json request(const json& r) {
    boost::system::error_code ec;
    boost::asio::write(socket_, boost::asio::buffer(r.dump() + "\n"), ec);
    if (ec) throw std::runtime_error("cannot send to vodomd at " + name_ + ": " + ec.message());
    return read_line();
  }
  const std::string& name() const { return name_; }

 private:
  json read_line() {
    boost::system::error_code ec;
    boost::asio::read_until(socket_, in_, '\n', ec);
    if (ec) throw std::runtime_error("vodomd at " + name_ + " closed the connection: " + ec.message());
    std::istream stream(&in_);
    std::string line;
    std::getline(stream, line);
    return json::parse(line, nullptr, false);
  }
  boost::asio::io_context io_;
  boost::asio::ip::tcp::socket socket_;
  boost::asio::streambuf in_;
  std::string name_;
};

// Every snapshot of a running vodomd, as ScannerPose.txt gives them (the
// corrected pose where there is one), in metres.
std::vector<NumberedPose> snapshots_of(const std::string& address) {
  Vodomd vodomd(address);
  std::vector<NumberedPose> out;
  std::int64_t since = 0;
  for (;;) {
    const json reply = vodomd.request({{"cmd", "snapshots"}, {"format", "text"}, {"limit", 5000}, {"since", since}});
    if (!reply.value("ok", false))
      throw std::runtime_error("vodomd at " + vodomd.name() + " refused its snapshots: " + reply.dump());
    const auto page = parse_scanner_poses(reply["text"].get<std::string>(), "the snapshots of " + vodomd.name(),
                                          reply.value("units", "mm") == "mm");
    out.insert(out.end(), page.begin(), page.end());
    if (!reply.value("more", false)) break;
    since = reply["last_seq"].get<std::int64_t>();
  }
  return out;
}

// The refined poses sent to a running vodomd as `correct` commands, oldest
// snapshot first (the newest one then holds the pose there). One line a
// scan: what vodomd answered; `refused` counts the refusals.
std::vector<std::string> feed_back(const std::string& address, const std::string& token,
                                   const std::vector<std::pair<long long, Pose>>& corrections, int& refused) {
  Vodomd vodomd(address);
  std::vector<std::string> out;
  refused = 0;
  for (const auto& [seq, T] : corrections) {
    json request = {{"cmd", "correct"}, {"seq", seq}, {"T_scanner", pose_json(T)}};
    if (!token.empty()) request["token"] = token;
    json reply = vodomd.request(request);
    // Control commands are rate-limited per address: wait as told, and again.
    for (int tries = 0; tries < 20 && reply.contains("error") && reply["error"].value("code", "") == "rate_limited";
         ++tries) {
      std::this_thread::sleep_for(std::chrono::duration<double>(std::min(5.0, reply["error"].value("retry_after_s", 0.5))));
      reply = vodomd.request(request);
    }
    char text[256];
    if (reply.value("ok", false)) {
      std::snprintf(text, sizeof text, "snapshot %lld: corrected by %.1f mm, %.3f deg%s", seq,
                    reply.value("correction_mm", 0.0), reply.value("correction_deg", 0.0),
                    reply.value("applied", false) ? "; the pose follows" : "");
      out.push_back(std::string(text) + (reply.contains("note") ? " (" + reply["note"].get<std::string>() + ")" : ""));
    } else {
      ++refused;
      std::snprintf(text, sizeof text, "snapshot %lld: refused: ", seq);
      out.push_back(text + (reply.is_object() && reply.contains("error") ? reply["error"].value("message", reply.dump())
                                                                        : std::string("no answer")));
    }
  }
  return out;
}

int run(int argc, char** argv) {
  std::string scans_dir, poses_path, host, out_path, merged_path, units = "mm", truth_path, feedback, token;
  int feedback_refused = 0;
  std::vector<std::string> files;
  bool as_json = false, compare = false;
  reg::Options options;
  int fix = -1;
  po::options_description o(
      "vodom register --scans DIR|FILE.ply... (--poses FILE | --host HOST[:PORT]) --out FILE [--json] "
      "[--merged OUT.ply] [--fix N] [--compare [--truth FILE]] [--feedback HOST[:PORT]]");
  o.add_options()("help,h", "this help")("scans", po::value(&scans_dir), "a folder of PLY scans (in name order)")(
      "poses", po::value(&poses_path),
      "the scanner poses: ScannerPose.txt (vodom snapshots --text) or TUM, one per scan")(
      "host", po::value(&host), "HOST[:PORT]: the poses are the snapshots of that running vodomd instead")(
      "units", po::value(&units), "lengths of a ScannerPose.txt: mm (default) or m")(
      "out", po::value(&out_path), "the refined poses, in the format of --poses")(
      "json", po::bool_switch(&as_json), "the report as JSON")(
      "merged", po::value(&merged_path), "all scans in one PLY cloud, placed by the refined poses")(
      "fix", po::value(&fix), "the scan (number in its name, or position from 1) whose pose holds (default: the first)")(
      "voxel", po::value(&options.voxel_m), "the finest ICP voxel in metres (default 0.04)")(
      "reach", po::value(&options.start_distance_m),
      "how far off a prior may be, metres: the first correspondence distance (default 0.6)")(
      "compare", po::bool_switch(&compare),
      "also register every pair from the odometer's prior, a prior 0.5 m / 10 deg off, and the identity")(
      "truth", po::value(&truth_path),
      "the true scanner poses (TUM, one per scan: a render's scans/truth.txt): every pose is judged against them, "
      "and --compare's reference (else the refined poses)")(
      "feedback", po::value(&feedback),
      "HOST[:PORT]: send the refined poses to that vodomd as corrections of its snapshots (ScannerPose.txt input)")(
      "token", po::value(&token), "--feedback: vodomd's control token, when it has one")(
      "files", po::value(&files)->multitoken(), "PLY scans");
  po::positional_options_description positional;
  positional.add("files", -1);
  po::variables_map vm;
  try {
    po::store(po::command_line_parser(argc, argv).options(o).positional(positional).run(), vm);
    if (vm.count("help")) {
      std::cout << o << "\n";
      return 0;
    }
    po::notify(vm);
  } catch (const po::error& e) {
    throw UsageError(e.what());
  }
  if (units != "mm" && units != "m") throw UsageError("--units must be mm or m");
  if (out_path.empty() && merged_path.empty() && !compare && !as_json && feedback.empty() && truth_path.empty())
    throw UsageError("nothing to write: give --out FILE (or --merged, --json, --compare, --truth, --feedback)");
  if (!(options.voxel_m >= 0.005 && options.voxel_m <= 1.0)) throw UsageError("--voxel must be within 0.005..1 m");
  if (!(options.start_distance_m > 0)) throw UsageError("--reach must be positive");

  if (poses_path.empty() == host.empty()) throw UsageError("give the poses: --poses FILE or --host HOST[:PORT]");
  const std::vector<fs::path> paths = scan_files(scans_dir, files);
  PoseFile poses;
  if (!host.empty()) {
    poses.scanner_pose = true;
    poses.numbered = snapshots_of(host);
  } else {
    poses.scanner_pose = is_scanner_pose_file(poses_path);
    if (poses.scanner_pose) {
      poses.numbered = load_scanner_poses(poses_path, units == "mm");
    } else {
      poses.stamped = load_trajectory(poses_path, TrajectoryFormat::tum);
    }
  }
  if (!feedback.empty() && !poses.scanner_pose)
    throw UsageError("--feedback needs the poses as ScannerPose.txt: its scan numbers are the snapshots' to correct");
  bool by_number = false;
  const auto pose_of = match(paths, poses, by_number);
  if (!feedback.empty() && !by_number)
    throw UsageError("--feedback needs every scan's file name to end in its snapshot's number (007.ply: snapshot 7), "
                     "so that each correction goes to its own snapshot");
  std::vector<std::string> warnings;
  if (!by_number && poses.size() != paths.size())
    warnings.push_back(std::to_string(paths.size()) + " scans and " + std::to_string(poses.size()) +
                       " poses: matched in order, the rest left out");

  // Read every scan; a bad one is said and left out, the rest go on.
  std::vector<reg::ScanInput> inputs(paths.size());
  std::vector<std::string> problems(paths.size());
  for (std::size_t i = 0; i < paths.size(); ++i) {
    inputs[i].name = paths[i].filename().string();
    if (pose_of[i]) inputs[i].prior = poses.pose(*pose_of[i]);
    try {
      inputs[i].points = load_ply_points(paths[i].string());
    } catch (const PointFileError& e) {
      problems[i] = e.what();
    }
  }
  // The gauge: the scan asked for, else the first that can be registered.
  if (fix >= 0) {
    int found = -1;
    for (std::size_t i = 0; i < paths.size(); ++i)
      if ((by_number && number_of(paths[i]) == fix) || (!by_number && static_cast<int>(i) + 1 == fix)) found = static_cast<int>(i);
    if (found < 0) throw UsageError("--fix " + std::to_string(fix) + ": no such scan");
    options.fix = found;
  } else {
    options.fix = -1;
    for (std::size_t i = 0; i < paths.size() && options.fix < 0; ++i)
      if (inputs[i].prior && problems[i].empty()) options.fix = static_cast<int>(i);
    if (options.fix < 0) throw std::runtime_error("no scan has both a readable cloud and a pose");
  }
  if (!inputs[static_cast<std::size_t>(options.fix)].prior || !problems[static_cast<std::size_t>(options.fix)].empty())
    throw UsageError("--fix: scan " + inputs[static_cast<std::size_t>(options.fix)].name +
                     " cannot hold the gauge (no pose or no cloud)");

  const reg::Result result = reg::register_scans(inputs, options);

  json report = {{"scans", json::array()}, {"pairs", json::array()}, {"warnings", warnings}};
  for (std::size_t i = 0; i < paths.size(); ++i) {
    const reg::ScanResult& s = result.scans[i];
    json j = {{"scan", inputs[i].name}, {"registered", s.registered && problems[i].empty()}};
    if (!problems[i].empty()) j["problem"] = problems[i];
    else if (!s.problem.empty()) j["problem"] = s.problem;
    if (inputs[i].prior) {
      j["correction_mm"] = s.correction_mm;
      j["correction_deg"] = s.correction_deg;
      j["T"] = pose_json(s.refined);
    }
    if (s.registered) {
      j["fitness"] = s.fitness;
      j["rmse_mm"] = 1e3 * s.rmse_m;
      j["overlap"] = s.overlap;
      json free = json::array();
      for (const reg::Direction& d : s.unconstrained) free.push_back(d.text());
      j["unconstrained"] = free;
    }
    j["fixed"] = static_cast<int>(i) == options.fix;
    report["scans"].push_back(j);
  }
  for (const reg::PairResult& p : result.pairs) {
    json j = {{"a", inputs[static_cast<std::size_t>(p.a)].name},
              {"b", inputs[static_cast<std::size_t>(p.b)].name},
              {"overlap", p.overlap},
              {"registered", p.registered},
              {"fitness", p.fitness},
              {"rmse_mm", 1e3 * p.rmse_m}};
    if (!p.problem.empty()) j["problem"] = p.problem;
    json free = json::array();
    for (const reg::Direction& d : p.unconstrained) free.push_back(d.text());
    j["unconstrained"] = free;
    report["pairs"].push_back(j);
  }

  // The true poses, one per scan in the scans' order (renders: scans/truth.txt).
  Trajectory truth;
  if (!truth_path.empty()) {
    truth = load_trajectory(truth_path, TrajectoryFormat::tum);
    if (truth.size() != paths.size())
      throw UsageError("--truth has " + std::to_string(truth.size()) + " poses for " + std::to_string(paths.size()) +
                       " scans");
    // Every pose against the truth, both taken relative to the scan that holds the gauge.
    const std::size_t f = static_cast<std::size_t>(options.fix);
    double prior_mm = 0, prior_deg = 0, refined_mm = 0, refined_deg = 0;
    for (std::size_t i = 0; i < paths.size(); ++i) {
      if (!inputs[i].prior) continue;
      const Pose t = truth[f].T.inverse(Eigen::Isometry) * truth[i].T;
      const Pose p = inputs[f].prior->inverse(Eigen::Isometry) * *inputs[i].prior;
      const Pose r = result.scans[f].refined.inverse(Eigen::Isometry) * result.scans[i].refined;
      json& j = report["scans"][i];
      j["prior_error_mm"] = 1e3 * (p.translation() - t.translation()).norm();
      j["prior_error_deg"] = angle_deg(p.linear().transpose() * t.linear());
      j["error_mm"] = 1e3 * (r.translation() - t.translation()).norm();
      j["error_deg"] = angle_deg(r.linear().transpose() * t.linear());
      prior_mm = std::max(prior_mm, j["prior_error_mm"].get<double>());
      prior_deg = std::max(prior_deg, j["prior_error_deg"].get<double>());
      refined_mm = std::max(refined_mm, j["error_mm"].get<double>());
      refined_deg = std::max(refined_deg, j["error_deg"].get<double>());
    }
    report["truth"] = {{"prior_error_mm", prior_mm}, {"prior_error_deg", prior_deg}, {"error_mm", refined_mm},
                       {"error_deg", refined_deg}};
  }

  if (compare) {
    // The thesis' experiment: how often ICP reaches the true alignment from
    // the odometer's prior, from a prior far off, and from nothing.
    std::vector<std::optional<Pose>> reference(paths.size());
    if (!truth.empty()) {
      for (std::size_t i = 0; i < paths.size(); ++i) reference[i] = truth[i].T;
    } else {
      for (std::size_t i = 0; i < paths.size(); ++i)
        if (result.scans[i].registered) reference[i] = result.scans[i].refined;
    }
    // The scans as registration prepared them, those with a reference.
    std::vector<std::shared_ptr<const reg::PreparedScan>> prepared(paths.size());
    for (std::size_t i = 0; i < paths.size(); ++i)
      if (reference[i]) prepared[i] = result.prepared[i];
    std::mt19937 rng(7);
    const char* starts[] = {"prior", "perturbed", "identity"};
    int tried = 0;
    std::array<int, 3> converged{};
    json rows = json::array();
    for (std::size_t a = 0; a < paths.size(); ++a) {
      for (std::size_t b = a + 1; b < paths.size(); ++b) {
        if (!prepared[a] || !prepared[b]) continue;
        const Pose truth = reference[a]->inverse() * *reference[b];
        if (reg::overlap(*prepared[a], *prepared[b], truth, options) < options.min_overlap) continue;
        ++tried;
        const Pose prior = inputs[a].prior->inverse() * *inputs[b].prior;
        const std::array<Pose, 3> from = {prior, perturbed(prior, 0.5, 10.0, rng), Pose::Identity()};
        json row = {{"a", inputs[a].name}, {"b", inputs[b].name}};
        for (int k = 0; k < 3; ++k) {
          const reg::PairResult r = reg::register_pair(*prepared[a], *prepared[b], from[static_cast<std::size_t>(k)], options);
          const double mm = 1e3 * (r.T_a_b.translation() - truth.translation()).norm();
          const double deg = angle_deg(r.T_a_b.linear().transpose() * truth.linear());
          const bool ok = mm < 10.0 && deg < 0.1;
          converged[static_cast<std::size_t>(k)] += ok;
          row[starts[k]] = {{"converged", ok}, {"error_mm", mm}, {"error_deg", deg}, {"fitness", r.fitness}};
        }
        rows.push_back(row);
      }
    }
    report["compare"] = {{"pairs", tried},
                         {"reference", truth_path.empty() ? "refined poses" : truth_path},
                         {"converged", {{"prior", converged[0]}, {"perturbed", converged[1]}, {"identity", converged[2]}}},
                         {"rows", rows}};
  }

  if (!out_path.empty()) {
    std::string text;
    if (poses.scanner_pose) {
      std::vector<NumberedPose> refined;
      for (std::size_t i = 0; i < paths.size(); ++i)
        if (pose_of[i]) refined.push_back({poses.numbered[*pose_of[i]].scan, result.scans[i].refined});
      text = scanner_pose_text(refined, units == "mm");
    } else {
      text = "# timestamp tx ty tz qx qy qz qw (vodom register)\n";
      for (std::size_t i = 0; i < paths.size(); ++i)
        if (pose_of[i])
          text += format_pose_line({poses.stamped[*pose_of[i]].t_ns, result.scans[i].refined}, TrajectoryFormat::tum) + "\n";
    }
    write_text(out_path, text);
  }
  if (!merged_path.empty()) {
    std::vector<Eigen::Vector3f> all;
    for (std::size_t i = 0; i < paths.size(); ++i) {
      if (!inputs[i].prior || !problems[i].empty()) continue;
      const Pose& T = result.scans[i].refined;
      for (const Eigen::Vector3d& p : inputs[i].points) all.push_back((T * p).cast<float>());
    }
    save_ply_cloud(merged_path, all);
  }

  if (!feedback.empty()) {
    // What registration moved (a pose it left as it was says nothing new).
    std::vector<std::pair<long long, Pose>> corrections;
    for (std::size_t i = 0; i < paths.size(); ++i)
      if (pose_of[i] && result.scans[i].registered &&
          (result.scans[i].correction_mm > 1e-3 || result.scans[i].correction_deg > 1e-5))
        corrections.emplace_back(poses.numbered[*pose_of[i]].scan, result.scans[i].refined);
    std::sort(corrections.begin(), corrections.end(), [](const auto& a, const auto& b) { return a.first < b.first; });
    report["feedback"] = feed_back(feedback, token, corrections, feedback_refused);
  }

  if (as_json) {
    std::cout << report.dump(2) << "\n";
  } else {
    for (const std::string& w : warnings) std::cerr << "warning: " << w << "\n";
    std::printf("%-16s %10s %9s %8s %8s %8s  %s\n", "scan", "corr. mm", "corr. deg", "fitness", "RMSE mm", "overlap",
                "unconstrained (the odometer's pose holds there)");
    for (const json& s : report["scans"]) {
      if (!s.value("registered", false)) {
        std::printf("%-16s %s\n", s["scan"].get<std::string>().c_str(),
                    ("not registered: " + s.value("problem", std::string("?"))).c_str());
        continue;
      }
      std::string free;
      for (const auto& d : s["unconstrained"]) free += (free.empty() ? "" : ", ") + d.get<std::string>();
      std::printf("%-16s %10.1f %9.3f %8.2f %8.2f %8.2f  %s%s\n", s["scan"].get<std::string>().c_str(),
                  s["correction_mm"].get<double>(), s["correction_deg"].get<double>(), s["fitness"].get<double>(),
                  s["rmse_mm"].get<double>(), s["overlap"].get<double>(), free.empty() ? "none" : free.c_str(),
                  s.value("fixed", false) ? " (holds the gauge)" : "");
    }
    if (report.contains("truth")) {
      const json& t = report["truth"];
      std::printf("\nagainst --truth (relative to the scan holding the gauge), largest: the poses given %.1f mm, "
                  "%.3f deg; registered %.2f mm, %.4f deg\n",
                  t["prior_error_mm"].get<double>(), t["prior_error_deg"].get<double>(), t["error_mm"].get<double>(),
                  t["error_deg"].get<double>());
    }
    if (report.contains("feedback")) {
      std::printf("\nfed back to %s:\n", feedback.c_str());
      for (const auto& line : report["feedback"]) std::printf("  %s\n", line.get<std::string>().c_str());
    }
    if (report.contains("compare")) {
      const json& c = report["compare"];
      const int n = c["pairs"].get<int>();
      std::printf("\ncompare (%d pairs, against the %s): converged from the odometer's prior %d, from 0.5 m / 10 deg "
                  "off %d, from the identity %d\n",
                  n, c["reference"].get<std::string>().c_str(), c["converged"]["prior"].get<int>(),
                  c["converged"]["perturbed"].get<int>(), c["converged"]["identity"].get<int>());
    }
  }
  if (feedback_refused > 0) {
    std::cerr << "vodom register: " << feedback_refused << " correction(s) refused by vodomd (see above)\n";
    return 1;
  }
  return 0;
}

}  // namespace
}  // namespace vodom

int main(int argc, char** argv) {
  try {
    return vodom::run(argc, argv);
  } catch (const vodom::UsageError& e) {
    std::cerr << "vodom register: " << e.what() << "\n";
    return 2;
  } catch (const std::exception& e) {
    std::cerr << "vodom register: error: " << e.what() << "\n";
    return 1;
  }
}
