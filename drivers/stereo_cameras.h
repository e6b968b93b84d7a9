// The rig's two cameras as one live FrameSource: each camera found by its
// identity, captured, the frames paired by time stamp, and each camera kept
// alive by a small state machine:
//
//   absent --(its identity appears)--> streaming --(ENODEV, POLLERR, or no
//   frame for a few periods)--> gone --(backoff elapsed, identity present,
//   opens)--> streaming ...
//
// A camera with another serial is never taken for one of the rig's. After a
// gap the next pair is flagged (StereoFrame::discontinuity): the odometer
// starts a new segment from its last good pose.
#pragma once

#include <deque>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "drivers/camera_directory.h"
#include "drivers/frame_source.h"
#include "drivers/stereo_pairing.h"
#include "drivers/v4l2_camera.h"

namespace vodom {

struct CameraSpec {
  std::string name;  // "left" / "right", for messages
  CameraSelector selector;
  CameraSettings settings;
};

struct StereoCameraOptions {
  CameraSpec left, right;
  StereoCalibration calibration;
  std::int64_t tolerance_ns = 0;  // 0: half a frame period
  int gone_after_periods = 5;     // no frame for this long: the camera is gone
  int backoff_initial_ms = 200;
  int backoff_max_ms = 5000;
};

class StereoCameraSource final : public FrameSource {
 public:
  using Clock = std::function<std::int64_t()>;  // monotonic nanoseconds

  // Opens what is connected. Throws CameraConfigError when a connected
  // camera cannot do its settings (naming what it offers).
  StereoCameraSource(StereoCameraOptions options, SysIo& io, CameraDirectory& directory, Clock clock = {});
  // The real cameras: system calls and the libusb directory, owned.
  static std::unique_ptr<StereoCameraSource> open(StereoCameraOptions options);
  ~StereoCameraSource() override;

  // Waits up to a few frame periods for a pair; empty when none came (a
  // camera missing): a live source never ends.
  std::optional<StereoFrame> next() override;
  bool live() const override { return true; }
  bool cameras_ok() const override;
  std::vector<CameraStatus> camera_status() const override { return status(); }
  // One line for logs and the hardware check.
  std::string summary() const;

  const StereoCalibration& calibration() const override { return options_.calibration; }
  std::string describe() const override;
  double nominal_fps() const override { return options_.left.settings.fps; }

  std::vector<CameraStatus> status() const;
  const PairingStats& pairing() const { return pairer_.stats(); }

 private:
  struct Slot {
    CameraSpec spec;
    std::unique_ptr<V4l2Camera> camera;
    CameraStatus status;
    std::int64_t last_frame_ns = 0;
    std::int64_t retry_at_ns = 0;
    int backoff_ms = 0;
    std::int64_t frames_before = 0, dropped_before = 0;  // of earlier openings
  };

  void service(Slot& slot, bool directory_changed);
  void lose(Slot& slot, const std::string& why);
  void poll_cameras(int timeout_ms, std::vector<StereoPair>& out);

  std::unique_ptr<CameraDirectory> owned_directory_;  // open(): declared first, destroyed last
  StereoCameraOptions options_;
  SysIo& io_;
  CameraDirectory& directory_;
  Clock clock_;
  Slot slots_[2];
  StereoPairer pairer_;
  std::deque<StereoPair> pending_;
  bool gap_ = true;  // the next pair starts a segment
  std::int64_t index_ = 0;
};

// What `vodom cameras` prints: every connected camera with its identity,
// video node, formats, sizes and rates, and current controls.
std::string camera_report(SysIo& io, CameraDirectory& directory);

}  // namespace vodom
