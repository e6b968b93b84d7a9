// V4L2 capture against the kernel API (linux/videodev2.h), through SysIo.
#include "drivers/v4l2_camera.h"

#include <fcntl.h>
#include <linux/videodev2.h>
#include <sys/ioctl.h>
#include <sys/mman.h>
#include <unistd.h>

#include <cerrno>
#include <cmath>
#include <cstring>
#include <ctime>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <sstream>

namespace vodom {

namespace {

class RealIo final : public SysIo {
 public:
  int open(const char* path, int flags) override { return ::open(path, flags | O_CLOEXEC); }
  int close(int fd) override { return ::close(fd); }
  int ioctl(int fd, unsigned long request, void* arg) override {
    int r;
    do {
      r = ::ioctl(fd, request, arg);
    } while (r == -1 && errno == EINTR);
    return r;
  }
  void* mmap(void* address, std::size_t length, int protection, int flags, int fd, off_t offset) override {
    return ::mmap(address, length, protection, flags, fd, offset);
  }
  int munmap(void* address, std::size_t length) override { return ::munmap(address, length); }
  int poll(pollfd* fds, nfds_t count, int timeout_ms) override { return ::poll(fds, count, timeout_ms); }
};

// Formats vodom reads, best first.
constexpr std::uint32_t kPreferred[] = {V4L2_PIX_FMT_GREY, V4L2_PIX_FMT_Y16, V4L2_PIX_FMT_YUYV,
                                        V4L2_PIX_FMT_MJPEG};

std::string errno_text(int error) { return std::strerror(error); }

bool gone(int error) { return error == ENODEV || error == ENXIO || error == EIO; }

std::vector<double> frame_rates(SysIo& io, int fd, std::uint32_t format, cv::Size size) {
  std::vector<double> rates;
  for (std::uint32_t i = 0;; ++i) {
    v4l2_frmivalenum e{};
    e.index = i;
    e.pixel_format = format;
    e.width = static_cast<std::uint32_t>(size.width);
    e.height = static_cast<std::uint32_t>(size.height);
    if (io.ioctl(fd, VIDIOC_ENUM_FRAMEINTERVALS, &e) != 0) break;
    if (e.type == V4L2_FRMIVAL_TYPE_DISCRETE) {
      if (e.discrete.numerator > 0)
        rates.push_back(static_cast<double>(e.discrete.denominator) / e.discrete.numerator);
    } else {
      // Continuous or stepwise: report the fastest and the slowest.
      if (e.stepwise.min.numerator > 0) {
        rates.push_back(static_cast<double>(e.stepwise.min.denominator) / e.stepwise.min.numerator);
      }
      if (e.stepwise.max.numerator > 0) {
        rates.push_back(static_cast<double>(e.stepwise.max.denominator) / e.stepwise.max.numerator);
      }
      break;
    }
  }
  return rates;
}

std::vector<FormatInfo> enumerate_formats(SysIo& io, int fd) {
  std::vector<FormatInfo> formats;
  for (std::uint32_t i = 0;; ++i) {
    v4l2_fmtdesc d{};
    d.index = i;
    d.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    if (io.ioctl(fd, VIDIOC_ENUM_FMT, &d) != 0) break;
    FormatInfo f;
    f.fourcc = fourcc_text(d.pixelformat);
    f.description = reinterpret_cast<const char*>(d.description);
    for (std::uint32_t k = 0;; ++k) {
      v4l2_frmsizeenum s{};
      s.index = k;
      s.pixel_format = d.pixelformat;
      if (io.ioctl(fd, VIDIOC_ENUM_FRAMESIZES, &s) != 0) break;
      if (s.type == V4L2_FRMSIZE_TYPE_DISCRETE) {
        const cv::Size size(static_cast<int>(s.discrete.width), static_cast<int>(s.discrete.height));
        f.sizes.push_back({size, frame_rates(io, fd, d.pixelformat, size)});
      } else {
        // Stepwise: the largest size stands for the range.
        const cv::Size size(static_cast<int>(s.stepwise.max_width), static_cast<int>(s.stepwise.max_height));
        f.sizes.push_back({size, frame_rates(io, fd, d.pixelformat, size)});
        break;
      }
    }
    formats.push_back(std::move(f));
  }
  return formats;
}

std::string offers(const std::vector<FormatInfo>& formats) {
  std::ostringstream out;
  bool first = true;
  for (const FormatInfo& f : formats) {
    for (const FormatInfo::Size& s : f.sizes) {
      out << (first ? "" : ", ") << f.fourcc << " " << s.size.width << "x" << s.size.height;
      first = false;
      if (!s.fps.empty()) {
        out << " @";
        for (std::size_t i = 0; i < s.fps.size(); ++i)
          out << (i ? "/" : " ") << std::round(s.fps[i] * 10) / 10;
        out << " fps";
      }
    }
  }
  return first ? "no capture format at all" : out.str();
}

std::int64_t now_monotonic_ns() {
  timespec ts{};
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return static_cast<std::int64_t>(ts.tv_sec) * 1'000'000'000 + ts.tv_nsec;
}

}  // namespace

SysIo& system_io() {
  static RealIo io;
  return io;
}

std::string fourcc_text(std::uint32_t f) {
  std::string s(4, ' ');
  for (int i = 0; i < 4; ++i) s[static_cast<std::size_t>(i)] = static_cast<char>((f >> (8 * i)) & 0xff);
  while (!s.empty() && s.back() == ' ') s.pop_back();
  return s;
}

CameraInfo query_camera(SysIo& io, const std::string& device) {
  const int fd = io.open(device.c_str(), O_RDWR | O_NONBLOCK);
  if (fd < 0) throw std::runtime_error(device + ": cannot open: " + errno_text(errno));
  CameraInfo info;
  info.device = device;
  v4l2_capability cap{};
  if (io.ioctl(fd, VIDIOC_QUERYCAP, &cap) != 0) {
    const int e = errno;
    io.close(fd);
    throw std::runtime_error(device + ": not a V4L2 device: " + errno_text(e));
  }
  info.driver = reinterpret_cast<const char*>(cap.driver);
  info.card = reinterpret_cast<const char*>(cap.card);
  info.bus_info = reinterpret_cast<const char*>(cap.bus_info);
  info.formats = enumerate_formats(io, fd);
  for (const std::uint32_t id : {V4L2_CID_EXPOSURE_AUTO, V4L2_CID_EXPOSURE_ABSOLUTE, V4L2_CID_GAIN,
                                 V4L2_CID_BRIGHTNESS, V4L2_CID_GAMMA}) {
    v4l2_queryctrl q{};
    q.id = id;
    if (io.ioctl(fd, VIDIOC_QUERYCTRL, &q) != 0 || (q.flags & V4L2_CTRL_FLAG_DISABLED)) continue;
    v4l2_control c{};
    c.id = id;
    ControlInfo ci;
    ci.name = reinterpret_cast<const char*>(q.name);
    ci.minimum = q.minimum;
    ci.maximum = q.maximum;
    ci.step = q.step;
    ci.default_value = q.default_value;
    ci.value = io.ioctl(fd, VIDIOC_G_CTRL, &c) == 0 ? c.value : q.default_value;
    info.controls.push_back(ci);
  }
  io.close(fd);
  return info;
}

V4l2Camera::V4l2Camera(SysIo& io, std::string device, const CameraSettings& settings)
    : io_(io), device_(std::move(device)), flip_(settings.flip) {
  fd_ = io_.open(device_.c_str(), O_RDWR | O_NONBLOCK);
  if (fd_ < 0) {
    const int e = errno;
    if (e == ENOENT || gone(e)) throw CameraGone(device_ + ": " + errno_text(e));
    throw std::runtime_error(device_ + ": cannot open: " + errno_text(e));
  }
  try {
    v4l2_capability cap{};
    if (io_.ioctl(fd_, VIDIOC_QUERYCAP, &cap) != 0) fail("VIDIOC_QUERYCAP", errno);
    const std::uint32_t caps = (cap.capabilities & V4L2_CAP_DEVICE_CAPS) ? cap.device_caps : cap.capabilities;
    if (!(caps & V4L2_CAP_VIDEO_CAPTURE) || !(caps & V4L2_CAP_STREAMING)) {
      throw CameraConfigError(device_ + ": not a streaming video capture device (" +
                              reinterpret_cast<const char*>(cap.card) + ")");
    }
    negotiate(settings);
    set_controls(settings);
    start(std::max(2, settings.buffers));
  } catch (...) {
    release();
    throw;
  }
}

V4l2Camera::~V4l2Camera() { release(); }

void V4l2Camera::fail(const std::string& what, int error) {
  if (gone(error)) throw CameraGone(device_ + ": " + what + ": " + errno_text(error));
  throw std::runtime_error(device_ + ": " + what + ": " + errno_text(error));
}

void V4l2Camera::negotiate(const CameraSettings& settings) {
  const std::vector<FormatInfo> formats = enumerate_formats(io_, fd_);
  // The preferred format that offers the size.
  for (const std::uint32_t candidate : kPreferred) {
    for (const FormatInfo& f : formats) {
      if (f.fourcc != fourcc_text(candidate)) continue;
      for (const FormatInfo::Size& s : f.sizes) {
        if (s.size == settings.size) {
          pixel_format_ = candidate;
          // A rate the camera lists, within 1 %.
          if (!s.fps.empty()) {
            bool ok = false;
            for (const double r : s.fps) ok |= std::abs(r - settings.fps) <= 0.01 * settings.fps;
            if (!ok) {
              throw CameraConfigError(device_ + ": " + f.fourcc + " " + std::to_string(s.size.width) + "x" +
                                      std::to_string(s.size.height) + " does not run at " +
                                      std::to_string(settings.fps) + " fps; the camera offers " +
                                      offers(formats));
            }
          }
          break;
        }
      }
      if (pixel_format_ != 0) break;
    }
    if (pixel_format_ != 0) break;
  }
  if (pixel_format_ == 0) {
    bool any = false;
    for (const FormatInfo& f : formats) {
      for (const std::uint32_t p : kPreferred) any |= f.fourcc == fourcc_text(p);
    }
    throw CameraConfigError(device_ + ": no " + std::string(any ? "" : "readable ") + "format at " +
                            std::to_string(settings.size.width) + "x" + std::to_string(settings.size.height) +
                            " (vodom reads GREY, Y16, YUYV, MJPG); the camera offers " + offers(formats));
  }
  v4l2_format fmt{};
  fmt.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  fmt.fmt.pix.width = static_cast<std::uint32_t>(settings.size.width);
  fmt.fmt.pix.height = static_cast<std::uint32_t>(settings.size.height);
  fmt.fmt.pix.pixelformat = pixel_format_;
  fmt.fmt.pix.field = V4L2_FIELD_NONE;
  if (io_.ioctl(fd_, VIDIOC_S_FMT, &fmt) != 0) fail("VIDIOC_S_FMT", errno);
  if (fmt.fmt.pix.pixelformat != pixel_format_ ||
      static_cast<int>(fmt.fmt.pix.width) != settings.size.width ||
      static_cast<int>(fmt.fmt.pix.height) != settings.size.height) {
    throw CameraConfigError(device_ + ": asked for " + fourcc_text(pixel_format_) + " " +
                            std::to_string(settings.size.width) + "x" + std::to_string(settings.size.height) +
                            ", the driver set " + fourcc_text(fmt.fmt.pix.pixelformat) + " " +
                            std::to_string(fmt.fmt.pix.width) + "x" + std::to_string(fmt.fmt.pix.height));
  }
  fourcc_ = fourcc_text(pixel_format_);
  size_ = settings.size;
  bytes_per_line_ = fmt.fmt.pix.bytesperline;

  v4l2_streamparm parm{};
  parm.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  parm.parm.capture.timeperframe.numerator = 1000;
  parm.parm.capture.timeperframe.denominator = static_cast<std::uint32_t>(std::lround(settings.fps * 1000));
  if (io_.ioctl(fd_, VIDIOC_S_PARM, &parm) == 0 && parm.parm.capture.timeperframe.numerator > 0) {
    fps_ = static_cast<double>(parm.parm.capture.timeperframe.denominator) /
           parm.parm.capture.timeperframe.numerator;
  } else {
    fps_ = settings.fps;  // the driver does not set rates (a triggered camera, say)
  }
}

void V4l2Camera::set_controls(const CameraSettings& settings) {
  auto set = [&](std::uint32_t id, const char* name, std::int32_t value) {
    v4l2_queryctrl q{};
    q.id = id;
    if (io_.ioctl(fd_, VIDIOC_QUERYCTRL, &q) != 0) {
      if (gone(errno)) fail("VIDIOC_QUERYCTRL", errno);
      throw CameraConfigError(device_ + ": the camera has no " + name + " control");
    }
    if (value < q.minimum || value > q.maximum) {
      throw CameraConfigError(device_ + ": " + name + " " + std::to_string(value) +
                              " is outside the camera's " + std::to_string(q.minimum) + ".." +
                              std::to_string(q.maximum));
    }
    v4l2_control c{};
    c.id = id;
    c.value = value;
    if (io_.ioctl(fd_, VIDIOC_S_CTRL, &c) != 0) fail(std::string("setting ") + name, errno);
  };
  if (settings.exposure_us) {
    set(V4L2_CID_EXPOSURE_AUTO, "exposure_auto", V4L2_EXPOSURE_MANUAL);
    // V4L2's absolute exposure counts in units of 100 microseconds.
    set(V4L2_CID_EXPOSURE_ABSOLUTE, "exposure_absolute",
        static_cast<std::int32_t>(std::max(1L, std::lround(*settings.exposure_us / 100.0))));
  }
  if (settings.gain) set(V4L2_CID_GAIN, "gain", *settings.gain);
}

void V4l2Camera::start(int count) {
  v4l2_requestbuffers req{};
  req.count = static_cast<std::uint32_t>(count);
  req.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  req.memory = V4L2_MEMORY_MMAP;
  if (io_.ioctl(fd_, VIDIOC_REQBUFS, &req) != 0) fail("VIDIOC_REQBUFS", errno);
  if (req.count < 2)
    throw std::runtime_error(device_ + ": the driver granted " + std::to_string(req.count) + " buffers");
  auto buffer = [](std::uint32_t index) {
    v4l2_buffer b{};
    b.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    b.memory = V4L2_MEMORY_MMAP;
    b.index = index;
    return b;
  };
  for (std::uint32_t i = 0; i < req.count; ++i) {
    v4l2_buffer b = buffer(i);
    if (io_.ioctl(fd_, VIDIOC_QUERYBUF, &b) != 0) fail("VIDIOC_QUERYBUF", errno);
    void* data = io_.mmap(nullptr, b.length, PROT_READ | PROT_WRITE, MAP_SHARED, fd_, b.m.offset);
    if (data == MAP_FAILED) fail("mmap", errno);
    buffers_.push_back({data, b.length});
  }
  for (std::uint32_t i = 0; i < req.count; ++i) {
    v4l2_buffer b = buffer(i);
    if (io_.ioctl(fd_, VIDIOC_QBUF, &b) != 0) fail("VIDIOC_QBUF", errno);
  }
  int type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  if (io_.ioctl(fd_, VIDIOC_STREAMON, &type) != 0) fail("VIDIOC_STREAMON", errno);
  streaming_ = true;
}

void V4l2Camera::release() noexcept {
  if (fd_ < 0) return;
  if (streaming_) {
    int type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    io_.ioctl(fd_, VIDIOC_STREAMOFF, &type);  // fails on a vanished device; the buffers go anyway
    streaming_ = false;
  }
  for (const Buffer& b : buffers_) io_.munmap(b.data, b.length);
  if (!buffers_.empty()) {
    v4l2_requestbuffers req{};
    req.count = 0;
    req.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    req.memory = V4L2_MEMORY_MMAP;
    io_.ioctl(fd_, VIDIOC_REQBUFS, &req);
  }
  buffers_.clear();
  io_.close(fd_);
  fd_ = -1;
}

cv::Mat V4l2Camera::convert(const Buffer& buffer, std::size_t used) const {
  const int w = size_.width, h = size_.height;
  cv::Mat out;
  switch (pixel_format_) {
    case V4L2_PIX_FMT_GREY: {
      const std::size_t step = bytes_per_line_ ? bytes_per_line_ : static_cast<std::size_t>(w);
      if (used < step * static_cast<std::size_t>(h)) return {};
      cv::Mat(h, w, CV_8U, buffer.data, step).copyTo(out);
      break;
    }
    case V4L2_PIX_FMT_Y16: {
      const std::size_t step = bytes_per_line_ ? bytes_per_line_ : static_cast<std::size_t>(2 * w);
      if (used < step * static_cast<std::size_t>(h)) return {};
      // Sensors put their 10 or 12 bits at the top of the 16.
      cv::Mat(h, w, CV_16U, buffer.data, step).convertTo(out, CV_8U, 1.0 / 256.0);
      break;
    }
    case V4L2_PIX_FMT_YUYV: {
      const std::size_t step = bytes_per_line_ ? bytes_per_line_ : static_cast<std::size_t>(2 * w);
      if (used < step * static_cast<std::size_t>(h)) return {};
      cv::extractChannel(cv::Mat(h, w, CV_8UC2, buffer.data, step), out, 0);
      break;
    }
    case V4L2_PIX_FMT_MJPEG: {
      out = cv::imdecode(cv::Mat(1, static_cast<int>(used), CV_8U, buffer.data), cv::IMREAD_GRAYSCALE);
      if (out.size() != size_) return {};
      break;
    }
    default:
      return {};
  }
  if (flip_) cv::flip(out, out, -1);
  return out;
}

GrabResult V4l2Camera::grab(int timeout_ms) {
  GrabResult result;
  if (fd_ < 0) throw CameraGone(device_ + ": closed");
  pollfd p{fd_, POLLIN, 0};
  const int n = io_.poll(&p, 1, timeout_ms);
  if (n < 0) {
    if (errno == EINTR) return result;
    fail("poll", errno);
  }
  if (n == 0) return result;
  if (p.revents & (POLLERR | POLLHUP | POLLNVAL))
    throw CameraGone(device_ + ": the device reports an error (unplugged?)");
  v4l2_buffer b{};
  b.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  b.memory = V4L2_MEMORY_MMAP;
  if (io_.ioctl(fd_, VIDIOC_DQBUF, &b) != 0) {
    if (errno == EAGAIN) return result;
    fail("VIDIOC_DQBUF", errno);
  }
  if (b.index >= buffers_.size())
    throw std::runtime_error(device_ + ": the driver returned buffer " + std::to_string(b.index));
  if (last_sequence_ && b.sequence > *last_sequence_ + 1) stats_.dropped += b.sequence - *last_sequence_ - 1;
  last_sequence_ = b.sequence;
  const bool monotonic = (b.flags & V4L2_BUF_FLAG_TIMESTAMP_MASK) == V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC;
  const std::int64_t stamp = static_cast<std::int64_t>(b.timestamp.tv_sec) * 1'000'000'000 +
                             static_cast<std::int64_t>(b.timestamp.tv_usec) * 1000;
  const bool broken = (b.flags & V4L2_BUF_FLAG_ERROR) != 0;
  cv::Mat image = broken ? cv::Mat() : convert(buffers_[b.index], b.bytesused);
  // Back to the driver before anything else can fail.
  if (io_.ioctl(fd_, VIDIOC_QBUF, &b) != 0) fail("VIDIOC_QBUF", errno);
  if (image.empty()) {
    ++stats_.dropped;  // a corrupt or short frame counts as dropped
    return result;
  }
  ++stats_.frames;
  result.status = GrabResult::Status::frame;
  result.image.t_ns = monotonic && stamp > 0 ? stamp : now_monotonic_ns();
  result.image.sequence = b.sequence;
  result.image.image = std::move(image);
  return result;
}

}  // namespace vodom
