// The one interface through which frames reach the odometer: cameras,
// recorded sequences and the synthetic renderer all implement it.
#pragma once

#include <cstdint>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

#include "core/calibration.h"
#include "core/types.h"

namespace vodom {

// A source that cannot be opened or read; the message names the file or device.
class SourceError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

enum class CameraState { absent, streaming, gone };
const char* to_string(CameraState state);

// One camera of a live source, for health.
struct CameraStatus {
  std::string name;      // "left" / "right"
  std::string identity;  // how the configuration names it (serial, by-id path)
  CameraState state = CameraState::absent;
  std::string device;  // the video node while streaming
  std::string format;  // e.g. "GREY 1280x1024 @ 60 fps"
  std::int64_t frames = 0, dropped = 0;
  int opens = 0;
  std::string last_error;
};

class FrameSource {
 public:
  virtual ~FrameSource() = default;

  // The next stereo pair, or empty at the end of a finite source.
  virtual std::optional<StereoFrame> next() = 0;
  // Back to the first frame (replays and renders; cameras cannot).
  virtual bool rewind() { return false; }

  virtual const StereoCalibration& calibration() const = 0;
  virtual std::string describe() const = 0;
  // Number of frames when known, else 0.
  virtual std::size_t size() const { return 0; }
  // Frames per second the source was recorded (or is rendered) at; 0 when unknown.
  virtual double nominal_fps() const { return 0.0; }
  // Ground truth of the left rectified camera in the world (camera-to-world), if any.
  virtual std::optional<Trajectory> groundtruth() const { return std::nullopt; }
  // A live source (cameras) never ends: an empty next() means "no frame now".
  virtual bool live() const { return false; }
  // Whether every camera is delivering, and each camera's account (empty for
  // sources without cameras).
  virtual bool cameras_ok() const { return true; }
  virtual std::vector<CameraStatus> camera_status() const { return {}; }

  // What the source skipped or noticed since the last call (frames without a
  // partner, unreadable files), one sentence each.
  std::vector<std::string> take_warnings() {
    std::vector<std::string> out;
    out.swap(warnings_);
    return out;
  }

 protected:
  void warn(std::string message) { warnings_.push_back(std::move(message)); }

 private:
  std::vector<std::string> warnings_;
};

}  // namespace vodom
