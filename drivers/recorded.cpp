// Folder readers for recorded stereo sequences. Problems that make a sequence
// unusable throw SourceError naming the file; frames that can be skipped are
// skipped with a warning.
#include "drivers/recorded.h"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <map>
#include <opencv2/imgcodecs.hpp>
#include <sstream>

#include "drivers/trajectory_file.h"

namespace vodom {
namespace fs = std::filesystem;

namespace {

bool is_image(const fs::path& p) {
  std::string ext = p.extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return std::tolower(c); });
  return ext == ".png" || ext == ".pgm" || ext == ".ppm" || ext == ".jpg" || ext == ".jpeg" ||
         ext == ".tif" || ext == ".tiff" || ext == ".bmp";
}

// Image files of a folder by stem, sorted by name.
std::map<std::string, std::string> images_by_stem(const fs::path& dir) {
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) throw SourceError(dir.string() + ": folder not found");
  std::map<std::string, std::string> images;
  for (const auto& entry : fs::directory_iterator(dir, ec)) {
    // Anything but a folder: whether it reads as an image is for the reader to say.
    if (!entry.is_directory() && is_image(entry.path())) {
      images[entry.path().stem().string()] = entry.path().string();
    }
  }
  if (ec) throw SourceError(dir.string() + ": cannot list: " + ec.message());
  if (images.empty()) throw SourceError(dir.string() + ": no images");
  return images;
}

std::vector<std::string> read_lines(const fs::path& file) {
  std::ifstream in(file);
  if (!in) throw SourceError(file.string() + ": cannot open the file");
  std::vector<std::string> lines;
  std::string line;
  while (std::getline(in, line)) {
    if (!line.empty() && line.back() == '\r') line.pop_back();
    const auto first = line.find_first_not_of(" \t");
    if (first == std::string::npos || line[first] == '#') continue;
    lines.push_back(line.substr(first));
  }
  return lines;
}

std::vector<std::int64_t> read_times(const fs::path& file) {
  std::vector<std::int64_t> times;
  int n = 0;
  for (const std::string& line : read_lines(file)) {
    ++n;
    std::istringstream fields(line);
    std::string first;
    fields >> first;
    std::int64_t t = 0;
    if (!parse_seconds(first, t)) {
      throw SourceError(file.string() + ": entry " + std::to_string(n) + " is not a time in seconds: '" +
                        line + "'");
    }
    times.push_back(t);
  }
  return times;
}

double fps_of(const std::vector<RecordedSequence::Entry>& entries) {
  if (entries.size() < 2) return 0.0;
  const double span = seconds(entries.back().t_ns - entries.front().t_ns);
  return span > 0 ? static_cast<double>(entries.size() - 1) / span : 0.0;
}

std::string summarise(const std::vector<std::string>& names, std::size_t max_names = 5) {
  std::string out;
  for (std::size_t i = 0; i < names.size() && i < max_names; ++i) out += (i ? ", " : "") + names[i];
  if (names.size() > max_names) out += ", ...";
  return out;
}

Pose rectified_from_raw(const cv::Matx33d& R_rect_raw) {
  Pose T = Pose::Identity();
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) T.linear()(r, c) = R_rect_raw(c, r);
  return T;
}

}  // namespace

RecordedSequence::RecordedSequence(std::string description, StereoCalibration calibration,
                                   std::vector<Entry> entries, std::optional<Trajectory> groundtruth,
                                   double fps, std::vector<std::string> open_warnings)
    : description_(std::move(description)),
      calibration_(std::move(calibration)),
      entries_(std::move(entries)),
      groundtruth_(std::move(groundtruth)),
      fps_(fps) {
  for (auto& w : open_warnings) warn(std::move(w));
}

std::optional<StereoFrame> RecordedSequence::next() {
  while (next_ < entries_.size()) {
    const Entry& e = entries_[next_];
    StereoFrame frame;
    frame.index = static_cast<std::int64_t>(next_);
    frame.t_ns = e.t_ns;
    frame.t_ns_right = e.t_ns_right;
    ++next_;
    frame.left = cv::imread(e.left, cv::IMREAD_UNCHANGED);
    frame.right = cv::imread(e.right, cv::IMREAD_UNCHANGED);
    if (frame.left.empty() || frame.right.empty()) {
      warn("skipped frame " + std::to_string(frame.index) + ": cannot read " +
           (frame.left.empty() ? e.left : e.right));
      continue;
    }
    if (frame.left.size() != frame.right.size()) {
      throw SourceError(e.right + ": image size differs from its left image " + e.left);
    }
    const cv::Size expected = calibration_.image_size;
    if (expected.area() > 0 && frame.left.size() != expected) {
      throw SourceError(e.left + ": image is " + std::to_string(frame.left.cols) + "x" +
                        std::to_string(frame.left.rows) + " but the calibration is for " +
                        std::to_string(expected.width) + "x" + std::to_string(expected.height));
    }
    return frame;
  }
  return std::nullopt;
}

SequenceLayout detect_layout(const std::string& dir) {
  const fs::path d(dir);
  std::error_code ec;
  if (!fs::is_directory(d, ec)) throw SourceError(dir + ": folder not found");
  if (fs::is_directory(d / "mav0", ec)) return SequenceLayout::euroc;
  if (fs::is_directory(d / "image_0", ec) && fs::exists(d / "calib.txt", ec)) return SequenceLayout::kitti;
  if (fs::is_directory(d / "left", ec)) return SequenceLayout::vodom;
  throw SourceError(dir +
                    ": not a sequence (expected left/ right/ times.txt stereoCalibration.yml, "
                    "or KITTI image_0/ image_1/ calib.txt, or EuRoC mav0/)");
}

std::unique_ptr<RecordedSequence> open_vodom_sequence(const std::string& dir) {
  const fs::path d(dir);
  const auto left = images_by_stem(d / "left");
  const auto right = images_by_stem(d / "right");
  const std::vector<std::int64_t> times = read_times(d / "times.txt");
  if (times.size() != left.size()) {
    throw SourceError((d / "times.txt").string() + ": has " + std::to_string(times.size()) +
                      " entries, left/ has " + std::to_string(left.size()) + " images");
  }
  StereoCalibration calibration = load_stereo_calibration((d / "stereoCalibration.yml").string());

  std::vector<RecordedSequence::Entry> entries;
  std::vector<std::string> unpaired, warnings;
  std::size_t i = 0;
  for (const auto& [stem, path] : left) {
    const auto r = right.find(stem);
    if (r == right.end()) {
      unpaired.push_back("left/" + stem);
    } else {
      entries.push_back({path, r->second, times[i], times[i]});
    }
    ++i;
  }
  for (const auto& [stem, path] : right) {
    if (!left.count(stem)) unpaired.push_back("right/" + stem);
  }
  if (!unpaired.empty()) {
    warnings.push_back(std::to_string(unpaired.size()) +
                       " images without a partner skipped: " + summarise(unpaired));
  }
  for (std::size_t k = 1; k < entries.size(); ++k) {
    if (entries[k].t_ns <= entries[k - 1].t_ns) {
      throw SourceError((d / "times.txt").string() + ": times do not increase at entry " +
                        std::to_string(k + 1));
    }
  }
  std::optional<Trajectory> gt;
  if (fs::exists(d / "groundtruth.txt")) {
    try {
      gt = load_trajectory((d / "groundtruth.txt").string(), TrajectoryFormat::tum);
    } catch (const TrajectoryError& e) {
      throw SourceError(e.what());
    }
  }
  const double fps = fps_of(entries);
  return std::make_unique<RecordedSequence>("vodom sequence " + dir, std::move(calibration),
                                            std::move(entries), std::move(gt), fps, std::move(warnings));
}

std::unique_ptr<RecordedSequence> open_kitti_sequence(const std::string& dir) {
  const fs::path d(dir);
  const auto left = images_by_stem(d / "image_0");
  const auto right = images_by_stem(d / "image_1");
  std::vector<std::int64_t> times = read_times(d / "times.txt");
  if (times.size() != left.size()) {
    throw SourceError((d / "times.txt").string() + ": has " + std::to_string(times.size()) +
                      " entries, image_0/ has " + std::to_string(left.size()) + " images");
  }

  // calib.txt: "P0: 12 numbers" ... ; P0 is the left camera, P1 the right.
  std::map<std::string, std::vector<double>> P;
  for (const std::string& line : read_lines(d / "calib.txt")) {
    std::istringstream fields(line);
    std::string key;
    fields >> key;
    std::vector<double> v;
    double x;
    while (fields >> x) v.push_back(x);
    if (!key.empty() && key.back() == ':') key.pop_back();
    P[key] = v;
  }
  for (const char* key : {"P0", "P1"}) {
    if (!P.count(key)) throw SourceError((d / "calib.txt").string() + ": missing key '" + key + "'");
    if (P[key].size() != 12) {
      throw SourceError((d / "calib.txt").string() + ": key '" + key + "' should have 12 numbers");
    }
  }
  const cv::Matx34d P0(P["P0"].data()), P1(P["P1"].data());
  if (!(P0(0, 0) > 0) || P1(0, 3) == P0(0, 3)) {
    throw SourceError((d / "calib.txt").string() + ": P0/P1 do not describe a stereo pair");
  }
  const cv::Mat first = cv::imread(left.begin()->second, cv::IMREAD_UNCHANGED);
  if (first.empty()) throw SourceError(left.begin()->second + ": cannot read the image");
  StereoCalibration calibration = calibration_from_rectified(P0, P1, first.size());

  std::vector<RecordedSequence::Entry> entries;
  std::vector<std::string> unpaired, warnings;
  std::size_t i = 0;
  for (const auto& [stem, path] : left) {
    const auto r = right.find(stem);
    if (r == right.end()) {
      unpaired.push_back("image_0/" + stem);
    } else {
      entries.push_back({path, r->second, times[i], times[i]});
    }
    ++i;
  }
  if (!unpaired.empty()) {
    warnings.push_back(std::to_string(unpaired.size()) +
                       " images without a partner skipped: " + summarise(unpaired));
  }

  // Ground truth, when the folder carries it (poses.txt: one 3x4 line per frame).
  std::optional<Trajectory> gt;
  if (fs::exists(d / "poses.txt")) {
    Trajectory t;
    try {
      t = load_trajectory((d / "poses.txt").string(), TrajectoryFormat::kitti);
    } catch (const TrajectoryError& e) {
      throw SourceError(e.what());
    }
    if (t.size() != times.size()) {
      warnings.push_back("poses.txt has " + std::to_string(t.size()) + " poses for " +
                         std::to_string(times.size()) + " frames; ground truth ignored");
    } else {
      for (std::size_t k = 0; k < t.size(); ++k) t[k].t_ns = times[k];
      gt = std::move(t);
    }
  }
  const double fps = fps_of(entries);
  return std::make_unique<RecordedSequence>("KITTI sequence " + dir, std::move(calibration),
                                            std::move(entries), std::move(gt), fps, std::move(warnings));
}

namespace {

struct EurocCamera {
  cv::Matx33d K;
  cv::Mat dist;
  cv::Size size;
  Pose T_body_cam;
  std::vector<std::pair<std::int64_t, std::string>> frames;  // listed in data.csv and present
  std::vector<std::string> missing;
};

EurocCamera read_euroc_camera(const fs::path& cam_dir) {
  EurocCamera cam;
  const std::string yaml = (cam_dir / "sensor.yaml").string();
  cv::FileStorage fsr;
  try {
    if (!fsr.open(yaml, cv::FileStorage::READ)) throw SourceError(yaml + ": cannot open the file");
  } catch (const cv::Exception& e) {
    throw SourceError(yaml + ": not readable YAML (" + e.msg + ")");
  }
  auto numbers = [&](const cv::FileNode& node, const std::string& key, std::size_t count) {
    if (node.empty() || !node.isSeq() || node.size() != count) {
      throw SourceError(yaml + ": key '" + key + "' should be a list of " + std::to_string(count) +
                        " numbers");
    }
    std::vector<double> v;
    for (std::size_t i = 0; i < count; ++i) {
      const cv::FileNode item = node[static_cast<int>(i)];
      if (!item.isReal() && !item.isInt()) throw SourceError(yaml + ": key '" + key + "' holds a non-number");
      v.push_back(item.real());
      if (!std::isfinite(v.back())) throw SourceError(yaml + ": key '" + key + "' is not finite");
    }
    return v;
  };
  const std::vector<double> intr = numbers(fsr["intrinsics"], "intrinsics", 4);
  const std::vector<double> res = numbers(fsr["resolution"], "resolution", 2);
  const cv::FileNode dist_node = fsr["distortion_coefficients"];
  const std::vector<double> dist =
      numbers(dist_node, "distortion_coefficients", dist_node.isSeq() ? dist_node.size() : 4);
  if (dist.size() != 4 && dist.size() != 5) {
    throw SourceError(yaml + ": key 'distortion_coefficients' should have 4 (radial-tangential) values");
  }
  const std::string model = fsr["distortion_model"].isString() ? fsr["distortion_model"].string() : "";
  if (!model.empty() && model != "radial-tangential") {
    throw SourceError(yaml + ": distortion_model '" + model + "' is not supported (radial-tangential is)");
  }
  const std::vector<double> T = numbers(fsr["T_BS"]["data"], "T_BS.data", 16);
  cam.K = cv::Matx33d(intr[0], 0, intr[2], 0, intr[1], intr[3], 0, 0, 1);
  cam.dist = cv::Mat::zeros(1, 5, CV_64F);
  for (std::size_t i = 0; i < dist.size(); ++i) cam.dist.at<double>(0, static_cast<int>(i)) = dist[i];
  cam.size = cv::Size(static_cast<int>(res[0]), static_cast<int>(res[1]));
  Eigen::Matrix4d m;
  for (int i = 0; i < 16; ++i) m(i / 4, i % 4) = T[static_cast<std::size_t>(i)];
  cam.T_body_cam.matrix() = m;

  const fs::path csv = cam_dir / "data.csv";
  int n = 0;
  for (const std::string& line : read_lines(csv)) {
    ++n;
    const auto comma = line.find(',');
    std::int64_t t = 0;
    try {
      if (comma == std::string::npos) throw std::invalid_argument("no comma");
      std::size_t used = 0;
      t = std::stoll(line.substr(0, comma), &used);
      if (used != comma) throw std::invalid_argument("trailing characters");
    } catch (const std::exception&) {
      throw SourceError(csv.string() + ": entry " + std::to_string(n) + " is not 'timestamp_ns,filename'");
    }
    std::string name = line.substr(comma + 1);
    name.erase(0, name.find_first_not_of(" \t"));
    const fs::path image = cam_dir / "data" / name;
    if (fs::exists(image)) {
      cam.frames.emplace_back(t, image.string());
    } else {
      cam.missing.push_back(name);
    }
  }
  return cam;
}

}  // namespace

std::unique_ptr<RecordedSequence> open_euroc_sequence(const std::string& dir) {
  const fs::path mav = fs::path(dir) / "mav0";
  EurocCamera cam0 = read_euroc_camera(mav / "cam0");
  EurocCamera cam1 = read_euroc_camera(mav / "cam1");
  std::vector<std::string> warnings;
  for (const auto* cam : {&cam0, &cam1}) {
    if (!cam->missing.empty()) {
      warnings.push_back(std::string(cam == &cam0 ? "cam0" : "cam1") + "/data.csv lists " +
                         std::to_string(cam->missing.size()) +
                         " images that are missing: " + summarise(cam->missing));
    }
  }
  if (cam0.size != cam1.size) throw SourceError(dir + ": cam0 and cam1 have different resolutions");

  // Pair by time stamp: the EuRoC cameras are triggered together, so a pair
  // shares its stamp to well under a millisecond.
  constexpr std::int64_t kTolerance = 1'000'000;
  std::vector<RecordedSequence::Entry> entries;
  std::size_t j = 0;
  int unpaired = 0;
  for (const auto& [t, path] : cam0.frames) {
    while (j < cam1.frames.size() && cam1.frames[j].first < t - kTolerance) {
      ++unpaired;
      ++j;
    }
    if (j < cam1.frames.size() && std::llabs(cam1.frames[j].first - t) <= kTolerance) {
      entries.push_back({path, cam1.frames[j].second, t, cam1.frames[j].first});
      ++j;
    } else {
      ++unpaired;
    }
  }
  unpaired += static_cast<int>(cam1.frames.size() - j);
  if (unpaired > 0) {
    warnings.push_back(std::to_string(unpaired) + " images without a partner within 1 ms skipped");
  }
  if (entries.empty()) throw SourceError(dir + ": no stereo pairs (cam0 and cam1 share no time stamps)");

  // OpenCV's R, T: p_cam1 = R p_cam0 + T, i.e. T_cam1_cam0.
  const Pose T_cam1_cam0 = cam1.T_body_cam.inverse() * cam0.T_body_cam;
  cv::Matx33d R;
  cv::Vec3d T;
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) R(r, c) = T_cam1_cam0.linear()(r, c);
    T[r] = T_cam1_cam0.translation()(r);
  }
  StereoCalibration calibration = calibration_from_raw(cam0.K, cam0.dist, cam1.K, cam1.dist, R, T, cam0.size);

  std::optional<Trajectory> gt;
  const fs::path gt_csv = mav / "state_groundtruth_estimate0" / "data.csv";
  if (fs::exists(gt_csv)) {
    const Pose T_body_rect = cam0.T_body_cam * rectified_from_raw(calibration.R_left);
    Trajectory t;
    int n = 0;
    for (const std::string& line : read_lines(gt_csv)) {
      ++n;
      std::vector<double> v;
      std::istringstream fields(line);
      std::string cell;
      std::int64_t stamp = 0;
      bool first = true;
      while (std::getline(fields, cell, ',')) {
        try {
          if (first) {
            stamp = std::stoll(cell);
          } else {
            v.push_back(std::stod(cell));
          }
        } catch (const std::exception&) {
          throw SourceError(gt_csv.string() + ": entry " + std::to_string(n) + " has a non-number");
        }
        first = false;
      }
      if (v.size() < 7) throw SourceError(gt_csv.string() + ": entry " + std::to_string(n) + " is too short");
      Pose T_world_body = Pose::Identity();
      T_world_body.translation() = Eigen::Vector3d(v[0], v[1], v[2]);
      T_world_body.linear() = Eigen::Quaterniond(v[3], v[4], v[5], v[6]).normalized().toRotationMatrix();
      t.push_back({stamp, T_world_body * T_body_rect});
    }
    gt = std::move(t);
  }
  const double fps = fps_of(entries);
  return std::make_unique<RecordedSequence>("EuRoC sequence " + dir, std::move(calibration),
                                            std::move(entries), std::move(gt), fps, std::move(warnings));
}

std::unique_ptr<RecordedSequence> open_sequence(const std::string& dir) {
  switch (detect_layout(dir)) {
    case SequenceLayout::euroc:
      return open_euroc_sequence(dir);
    case SequenceLayout::kitti:
      return open_kitti_sequence(dir);
    case SequenceLayout::vodom:
      return open_vodom_sequence(dir);
  }
  throw SourceError(dir + ": unknown layout");
}

SequenceWriter::SequenceWriter(std::string out_dir) : dir_(std::move(out_dir)) {
  namespace fs = std::filesystem;
  std::error_code ec;
  fs::create_directories(fs::path(dir_) / "left", ec);
  if (!ec) fs::create_directories(fs::path(dir_) / "right", ec);
  if (ec) throw SourceError(dir_ + ": cannot create the sequence folders: " + ec.message());
  times_.open(fs::path(dir_) / "times.txt", std::ios::trunc);
  if (!times_) throw SourceError(dir_ + "/times.txt: cannot open for writing");
}

void SequenceWriter::write(const StereoFrame& frame) {
  namespace fs = std::filesystem;
  char name[32];
  std::snprintf(name, sizeof name, "%06d.png", frames_);
  const fs::path left = fs::path(dir_) / "left" / name;
  const fs::path right = fs::path(dir_) / "right" / name;
  const std::vector<int> png = {cv::IMWRITE_PNG_COMPRESSION, 1};
  if (!cv::imwrite(left.string(), frame.left, png))
    throw SourceError(left.string() + ": cannot write the image");
  if (!cv::imwrite(right.string(), frame.right, png))
    throw SourceError(right.string() + ": cannot write the image");
  times_ << format_seconds(frame.t_ns) << '\n' << std::flush;
  if (!times_) throw SourceError(dir_ + "/times.txt: write failed");
  ++frames_;
}

void SequenceWriter::finish(const StereoCalibration& calibration,
                            const std::optional<Trajectory>& groundtruth) {
  namespace fs = std::filesystem;
  times_.close();
  if (!times_) throw SourceError(dir_ + "/times.txt: write failed");
  save_stereo_calibration((fs::path(dir_) / "stereoCalibration.yml").string(), calibration, LengthUnit::mm);
  if (groundtruth)
    save_trajectory((fs::path(dir_) / "groundtruth.txt").string(), *groundtruth, TrajectoryFormat::tum);
}

}  // namespace vodom
