// One V4L2 camera: capabilities, format negotiation, controls, mmap streaming.
//
// Pixel formats in order of preference: GREY (Y8), Y16, YUYV (its Y plane),
// MJPEG (decoded, when that is all the camera offers). Time stamps are the
// driver's monotonic buffer stamps (start of exposure where the driver says
// so), drops are counted from gaps in the buffer sequence numbers.
#pragma once

#include <cstdint>
#include <opencv2/core.hpp>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

#include "drivers/stereo_pairing.h"
#include "drivers/sys_io.h"

namespace vodom {

// The camera is gone (unplugged, ENODEV); the message names the device.
class CameraGone : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// A configuration the camera cannot do; the message says what it offers instead.
class CameraConfigError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

struct CameraSettings {
  cv::Size size{1280, 1024};
  double fps = 60.0;
  std::optional<double> exposure_us;  // manual exposure when set
  std::optional<int> gain;            // manual gain when set
  bool flip = false;                  // rotate by 180 degrees (cameras mounted upside down)
  int buffers = 4;
};

struct FormatInfo {
  std::string fourcc;
  std::string description;
  struct Size {
    cv::Size size;
    std::vector<double> fps;
  };
  std::vector<Size> sizes;
};

struct ControlInfo {
  std::string name;
  std::int32_t value = 0, minimum = 0, maximum = 0, step = 1, default_value = 0;
};

struct CameraInfo {
  std::string device, driver, card, bus_info;
  std::vector<FormatInfo> formats;
  std::vector<ControlInfo> controls;
};

// What the camera offers, read without streaming. Throws SourceError-like
// std::runtime_error when the node cannot be opened or is not a capture device.
CameraInfo query_camera(SysIo& io, const std::string& device);

struct GrabResult {
  enum class Status { frame, timeout } status = Status::timeout;
  TimedImage image;  // 8-bit grey, flipped when configured
};

struct CaptureStats {
  std::int64_t frames = 0;
  std::int64_t dropped = 0;  // from gaps in the driver's sequence numbers
};

class V4l2Camera {
 public:
  // Opens, negotiates and starts streaming. Throws CameraConfigError when the
  // camera cannot do `settings` (naming what it can), CameraGone when it vanishes.
  V4l2Camera(SysIo& io, std::string device, const CameraSettings& settings);
  ~V4l2Camera();
  V4l2Camera(const V4l2Camera&) = delete;
  V4l2Camera& operator=(const V4l2Camera&) = delete;

  // Waits up to `timeout_ms` for a frame. Throws CameraGone on ENODEV or POLLERR.
  GrabResult grab(int timeout_ms);
  int fd() const { return fd_; }
  const std::string& device() const { return device_; }
  const std::string& fourcc() const { return fourcc_; }
  cv::Size size() const { return size_; }
  double fps() const { return fps_; }
  const CaptureStats& stats() const { return stats_; }

 private:
  struct Buffer {
    void* data = nullptr;
    std::size_t length = 0;
  };
  void negotiate(const CameraSettings& settings);
  void set_controls(const CameraSettings& settings);
  void start(int count);
  void release() noexcept;
  [[noreturn]] void fail(const std::string& what, int error);
  cv::Mat convert(const Buffer& buffer, std::size_t used) const;

  SysIo& io_;
  std::string device_;
  int fd_ = -1;
  std::uint32_t pixel_format_ = 0;
  std::string fourcc_;
  cv::Size size_;
  std::uint32_t bytes_per_line_ = 0;
  double fps_ = 0;
  bool flip_ = false;
  bool streaming_ = false;
  std::vector<Buffer> buffers_;
  std::optional<std::uint32_t> last_sequence_;
  CaptureStats stats_;
};

std::string fourcc_text(std::uint32_t fourcc);

}  // namespace vodom
