// Replay of recorded sequences: the vodom layout (docs/formats.md), KITTI
// odometry and EuRoC MAV, each read unchanged.
#pragma once

#include <fstream>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "drivers/frame_source.h"

namespace vodom {

class RecordedSequence : public FrameSource {
 public:
  struct Entry {
    std::string left, right;  // image paths
    std::int64_t t_ns = 0, t_ns_right = 0;
  };

  RecordedSequence(std::string description, StereoCalibration calibration, std::vector<Entry> entries,
                   std::optional<Trajectory> groundtruth, double fps, std::vector<std::string> open_warnings);

  // Skips (with a warning) a pair whose image cannot be read; throws
  // SourceError when an image's size disagrees with the calibration.
  std::optional<StereoFrame> next() override;
  bool rewind() override {
    next_ = 0;
    return true;
  }
  const StereoCalibration& calibration() const override { return calibration_; }
  std::string describe() const override { return description_; }
  std::size_t size() const override { return entries_.size(); }
  double nominal_fps() const override { return fps_; }
  std::optional<Trajectory> groundtruth() const override { return groundtruth_; }
  const std::vector<Entry>& entries() const { return entries_; }

 private:
  std::string description_;
  StereoCalibration calibration_;
  std::vector<Entry> entries_;
  std::optional<Trajectory> groundtruth_;
  double fps_;
  std::size_t next_ = 0;
};

enum class SequenceLayout { vodom, kitti, euroc };

// Which layout a folder holds; throws SourceError saying what was expected.
SequenceLayout detect_layout(const std::string& dir);

std::unique_ptr<RecordedSequence> open_vodom_sequence(const std::string& dir);
std::unique_ptr<RecordedSequence> open_kitti_sequence(const std::string& dir);
std::unique_ptr<RecordedSequence> open_euroc_sequence(const std::string& dir);
// Any of the three, by detect_layout.
std::unique_ptr<RecordedSequence> open_sequence(const std::string& dir);

// Writes a vodom sequence (docs/formats.md) frame by frame: left/ and
// right/ PNGs numbered from 000000, times.txt flushed with every frame (a
// recording cut short keeps what it wrote), the calibration at the end.
class SequenceWriter {
 public:
  // Creates the folders; throws SourceError when it cannot.
  explicit SequenceWriter(std::string out_dir);
  void write(const StereoFrame& frame);
  void finish(const StereoCalibration& calibration,
              const std::optional<Trajectory>& groundtruth = std::nullopt);
  int frames() const { return frames_; }

 private:
  std::string dir_;
  std::ofstream times_;
  int frames_ = 0;
};

}  // namespace vodom
