// The fake V4L2 kernel: frames are produced on demand, one per DQBUF.
#include "tests/support/fake_v4l2.h"

#include <linux/videodev2.h>
#include <sys/mman.h>

#include <cerrno>
#include <chrono>
#include <cstring>
#include <opencv2/imgcodecs.hpp>
#include <thread>

namespace vodom::test {

namespace {
constexpr off_t kBufferStride = 1 << 24;

std::int64_t now_ns() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(std::chrono::steady_clock::now().time_since_epoch())
      .count();
}

void copy_name(unsigned char* dst, std::size_t n, const std::string& text) {
  std::memset(dst, 0, n);
  std::memcpy(dst, text.data(), std::min(n - 1, text.size()));
}
}  // namespace

cv::Mat FakeV4l2::pattern(cv::Size size, std::int64_t sequence) {
  cv::Mat m(size, CV_8U);
  for (int y = 0; y < size.height; ++y) {
    auto* row = m.ptr<unsigned char>(y);
    for (int x = 0; x < size.width; ++x)
      row[x] = static_cast<unsigned char>((x * 3 + y * 5 + sequence * 7) & 0xff);
  }
  return m;
}

void FakeV4l2::plug(const std::string& node, FakeCameraSpec spec) {
  std::lock_guard lock(mutex_);
  auto d = std::make_shared<Device>();
  d->spec = std::move(spec);
  d->controls[V4L2_CID_EXPOSURE_AUTO] = V4L2_EXPOSURE_APERTURE_PRIORITY;
  d->controls[V4L2_CID_EXPOSURE_ABSOLUTE] = 100;
  d->controls[V4L2_CID_GAIN] = 0;
  for (const auto& [other, device] : nodes_)
    d->slot_base = std::max(d->slot_base, device->slot_base + device->sequence);
  nodes_[node] = d;  // a replug is a new device behind the node
  changed_ = true;
}

void FakeV4l2::unplug(const std::string& node) {
  std::lock_guard lock(mutex_);
  const auto it = nodes_.find(node);
  if (it == nodes_.end()) return;
  it->second->plugged = false;
  nodes_.erase(it);
  changed_ = true;
}

void FakeV4l2::unplug_after(const std::string& node, int frames) {
  std::lock_guard lock(mutex_);
  nodes_.at(node)->unplug_countdown = frames;
}

void FakeV4l2::set_paced(bool paced) {
  std::lock_guard lock(mutex_);
  paced_ = paced;
  origin_ns_ = now_ns();
}

std::int64_t FakeV4l2::slot_ns(const Device& d) {
  return static_cast<std::int64_t>(static_cast<double>(d.slot_base + d.sequence) * 1e9 / d.fps);
}

std::int64_t FakeV4l2::due_ns(const Device& d) const { return origin_ns_ + slot_ns(d); }

int FakeV4l2::open_descriptors() const {
  std::lock_guard lock(mutex_);
  return static_cast<int>(fds_.size());
}

int FakeV4l2::mapped_buffers() const {
  std::lock_guard lock(mutex_);
  return static_cast<int>(mapped_.size());
}

std::int32_t FakeV4l2::control(const std::string& node, std::uint32_t id) const {
  std::lock_guard lock(mutex_);
  return nodes_.at(node)->controls.at(id);
}

int FakeV4l2::fail(int error) const {
  errno = error;
  return -1;
}

int FakeV4l2::open(const char* path, int) {
  std::lock_guard lock(mutex_);
  const auto it = nodes_.find(path);
  if (it == nodes_.end()) return fail(ENOENT);
  const int fd = next_fd_++;
  fds_[fd] = {it->second};
  return fd;
}

int FakeV4l2::close(int fd) {
  std::lock_guard lock(mutex_);
  const auto it = fds_.find(fd);
  if (it == fds_.end()) return fail(EBADF);
  Device& d = *it->second.device;
  d.streaming = false;
  d.queued.clear();
  fds_.erase(it);
  return 0;
}

void FakeV4l2::fill(Device& d, std::size_t index, std::uint32_t& used) {
  // The scene at this frame's slot: a camera plugged in again shows what
  // the others show at the same instant, not its own first frames.
  const cv::Mat p = d.spec.image ? d.spec.image(d.slot_base + d.sequence) : pattern(d.size, d.sequence);
  std::vector<unsigned char>& b = d.buffers[index];
  const int w = d.size.width, h = d.size.height;
  switch (d.fourcc) {
    case V4L2_PIX_FMT_GREY:
      std::memcpy(b.data(), p.data, static_cast<std::size_t>(w * h));
      used = static_cast<std::uint32_t>(w * h);
      break;
    case V4L2_PIX_FMT_Y16:
      for (int i = 0; i < w * h; ++i) {
        b[2 * i] = 0x5a;  // low bits a 12-bit sensor would leave
        b[2 * i + 1] = p.data[i];
      }
      used = static_cast<std::uint32_t>(2 * w * h);
      break;
    case V4L2_PIX_FMT_YUYV:
      for (int i = 0; i < w * h; ++i) {
        b[2 * i] = p.data[i];
        b[2 * i + 1] = 128;
      }
      used = static_cast<std::uint32_t>(2 * w * h);
      break;
    case V4L2_PIX_FMT_MJPEG: {
      std::vector<unsigned char> jpeg;
      cv::imencode(".jpg", p, jpeg, {cv::IMWRITE_JPEG_QUALITY, 95});
      std::memcpy(b.data(), jpeg.data(), std::min(jpeg.size(), b.size()));
      used = static_cast<std::uint32_t>(jpeg.size());
      break;
    }
    default:
      used = 0;
  }
}

int FakeV4l2::ioctl(int fd, unsigned long request, void* arg) {
  std::lock_guard lock(mutex_);
  const auto it = fds_.find(fd);
  if (it == fds_.end()) return fail(EBADF);
  Device& d = *it->second.device;
  if (!d.plugged) return fail(ENODEV);
  const FakeFormat* format = nullptr;
  auto find_format = [&](std::uint32_t fourcc) {
    for (const FakeFormat& f : d.spec.formats) {
      if (f.fourcc == fourcc) return &f;
    }
    return static_cast<const FakeFormat*>(nullptr);
  };
  switch (request) {
    case VIDIOC_QUERYCAP: {
      auto* c = static_cast<v4l2_capability*>(arg);
      std::memset(c, 0, sizeof *c);
      copy_name(c->driver, sizeof c->driver, "fake");
      copy_name(c->card, sizeof c->card, "Fake camera " + d.spec.serial);
      copy_name(c->bus_info, sizeof c->bus_info, "usb-fake");
      c->capabilities = V4L2_CAP_VIDEO_CAPTURE | V4L2_CAP_STREAMING | V4L2_CAP_DEVICE_CAPS;
      c->device_caps = V4L2_CAP_VIDEO_CAPTURE | V4L2_CAP_STREAMING;
      return 0;
    }
    case VIDIOC_ENUM_FMT: {
      auto* f = static_cast<v4l2_fmtdesc*>(arg);
      if (f->index >= d.spec.formats.size()) return fail(EINVAL);
      f->pixelformat = d.spec.formats[f->index].fourcc;
      copy_name(f->description, sizeof f->description, "fake format");
      return 0;
    }
    case VIDIOC_ENUM_FRAMESIZES: {
      auto* s = static_cast<v4l2_frmsizeenum*>(arg);
      format = find_format(s->pixel_format);
      if (!format || s->index >= format->sizes.size()) return fail(EINVAL);
      s->type = V4L2_FRMSIZE_TYPE_DISCRETE;
      s->discrete.width = static_cast<std::uint32_t>(format->sizes[s->index].width);
      s->discrete.height = static_cast<std::uint32_t>(format->sizes[s->index].height);
      return 0;
    }
    case VIDIOC_ENUM_FRAMEINTERVALS: {
      auto* e = static_cast<v4l2_frmivalenum*>(arg);
      format = find_format(e->pixel_format);
      if (!format || e->index >= format->fps.size()) return fail(EINVAL);
      e->type = V4L2_FRMIVAL_TYPE_DISCRETE;
      e->discrete.numerator = 1000;
      e->discrete.denominator = static_cast<std::uint32_t>(format->fps[e->index] * 1000);
      return 0;
    }
    case VIDIOC_S_FMT: {
      auto* f = static_cast<v4l2_format*>(arg);
      if (d.streaming) return fail(EBUSY);
      format = find_format(f->fmt.pix.pixelformat);
      if (!format) format = &d.spec.formats.front();  // drivers fall back, they do not fail
      const cv::Size want(static_cast<int>(f->fmt.pix.width), static_cast<int>(f->fmt.pix.height));
      cv::Size got = format->sizes.front();
      for (const cv::Size& s : format->sizes) {
        if (s == want) got = s;
      }
      f->fmt.pix.pixelformat = format->fourcc;
      f->fmt.pix.width = static_cast<std::uint32_t>(got.width);
      f->fmt.pix.height = static_cast<std::uint32_t>(got.height);
      const int bpp = format->fourcc == V4L2_PIX_FMT_GREY ? 1 : 2;
      f->fmt.pix.bytesperline =
          format->fourcc == V4L2_PIX_FMT_MJPEG ? 0 : static_cast<std::uint32_t>(bpp * got.width);
      f->fmt.pix.sizeimage = static_cast<std::uint32_t>(2 * got.area());
      d.fourcc = format->fourcc;
      d.size = got;
      return 0;
    }
    case VIDIOC_S_PARM: {
      auto* p = static_cast<v4l2_streamparm*>(arg);
      if (p->parm.capture.timeperframe.denominator == 0) return fail(EINVAL);
      d.fps = static_cast<double>(p->parm.capture.timeperframe.denominator) /
              p->parm.capture.timeperframe.numerator;
      return 0;
    }
    case VIDIOC_QUERYCTRL: {
      auto* q = static_cast<v4l2_queryctrl*>(arg);
      if (!d.controls.count(q->id)) return fail(EINVAL);
      q->flags = 0;
      q->minimum = q->id == V4L2_CID_EXPOSURE_ABSOLUTE ? 1 : 0;
      q->maximum = q->id == V4L2_CID_EXPOSURE_ABSOLUTE ? 10000 : q->id == V4L2_CID_GAIN ? 48 : 3;
      q->step = 1;
      q->default_value = d.controls[q->id];
      copy_name(q->name, sizeof q->name,
                q->id == V4L2_CID_GAIN            ? "Gain"
                : q->id == V4L2_CID_EXPOSURE_AUTO ? "Auto Exposure"
                                                  : "Exposure");
      return 0;
    }
    case VIDIOC_G_CTRL:
    case VIDIOC_S_CTRL: {
      auto* c = static_cast<v4l2_control*>(arg);
      if (!d.controls.count(c->id)) return fail(EINVAL);
      if (request == VIDIOC_S_CTRL) d.controls[c->id] = c->value;
      c->value = d.controls[c->id];
      return 0;
    }
    case VIDIOC_REQBUFS: {
      auto* r = static_cast<v4l2_requestbuffers*>(arg);
      if (r->memory != V4L2_MEMORY_MMAP) return fail(EINVAL);
      if (d.streaming) return fail(EBUSY);
      d.buffers.assign(r->count,
                       std::vector<unsigned char>(static_cast<std::size_t>(2 * d.size.area() + 4096)));
      d.queued.clear();
      return 0;
    }
    case VIDIOC_QUERYBUF: {
      auto* b = static_cast<v4l2_buffer*>(arg);
      if (b->index >= d.buffers.size()) return fail(EINVAL);
      b->length = static_cast<std::uint32_t>(d.buffers[b->index].size());
      b->m.offset = static_cast<std::uint32_t>(b->index * kBufferStride);
      return 0;
    }
    case VIDIOC_QBUF: {
      auto* b = static_cast<v4l2_buffer*>(arg);
      if (b->index >= d.buffers.size()) return fail(EINVAL);
      for (const int q : d.queued) {
        if (q == static_cast<int>(b->index)) return fail(EINVAL);  // queued twice
      }
      d.queued.push_back(static_cast<int>(b->index));
      return 0;
    }
    case VIDIOC_DQBUF: {
      auto* b = static_cast<v4l2_buffer*>(arg);
      if (!d.streaming || d.queued.empty()) return fail(EAGAIN);
      if (paced_) {
        const std::int64_t now = now_ns();
        if (now < due_ns(d)) return fail(EAGAIN);
        // The frames that came while no one was reading are lost (a camera
        // plugged in late starts at the current slot this way too).
        const auto latest = static_cast<std::int64_t>(static_cast<double>(now - origin_ns_) * d.fps / 1e9);
        d.sequence = std::max(d.sequence, latest - d.slot_base);
      }
      const int index = d.queued.front();
      d.queued.erase(d.queued.begin());
      b->index = static_cast<std::uint32_t>(index);
      fill(d, static_cast<std::size_t>(index), b->bytesused);
      b->sequence = static_cast<std::uint32_t>(d.sequence);
      b->flags = V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC | V4L2_BUF_FLAG_DONE;
      // Paced: the monotonic clock; unpaced: a clock of its own that starts at 1 s.
      const std::int64_t t = d.spec.phase_ns + (paced_ ? origin_ns_ : 1'000'000'000) + slot_ns(d);
      b->timestamp.tv_sec = t / 1'000'000'000;
      b->timestamp.tv_usec = (t % 1'000'000'000) / 1000;
      if (d.spec.drop_after.count(d.sequence)) d.sequence += 1;  // the driver lost the next frame
      d.sequence += 1;
      if (d.unplug_countdown > 0 && --d.unplug_countdown == 0) {
        d.plugged = false;
        for (auto n = nodes_.begin(); n != nodes_.end(); ++n) {
          if (n->second.get() == &d) {
            nodes_.erase(n);
            break;
          }
        }
        changed_ = true;
      }
      return 0;
    }
    case VIDIOC_STREAMON:
      if (d.buffers.empty()) return fail(EINVAL);
      d.streaming = true;
      return 0;
    case VIDIOC_STREAMOFF:
      d.streaming = false;
      d.queued.clear();
      return 0;
    default:
      return fail(ENOTTY);
  }
}

void* FakeV4l2::mmap(void*, std::size_t length, int, int, int fd, off_t offset) {
  std::lock_guard lock(mutex_);
  const auto it = fds_.find(fd);
  if (it == fds_.end()) {
    errno = EBADF;
    return MAP_FAILED;
  }
  Device& d = *it->second.device;
  const auto index = static_cast<std::size_t>(offset / kBufferStride);
  if (!d.plugged || index >= d.buffers.size() || length > d.buffers[index].size()) {
    errno = d.plugged ? EINVAL : ENODEV;
    return MAP_FAILED;
  }
  void* p = d.buffers[index].data();
  mapped_[p] = length;
  return p;
}

int FakeV4l2::munmap(void* address, std::size_t) {
  std::lock_guard lock(mutex_);
  if (!mapped_.erase(address)) return fail(EINVAL);
  return 0;
}

int FakeV4l2::poll(pollfd* fds, nfds_t count, int timeout_ms) {
  int ready = 0;
  std::int64_t wake = timeout_ms > 0 ? now_ns() + std::min(timeout_ms, 5) * 1'000'000LL : 0;
  {
    std::lock_guard lock(mutex_);
    const std::int64_t now = now_ns();
    for (nfds_t i = 0; i < count; ++i) {
      fds[i].revents = 0;
      const auto it = fds_.find(fds[i].fd);
      if (it == fds_.end()) {
        fds[i].revents = POLLNVAL;
      } else if (!it->second.device->plugged) {
        fds[i].revents = POLLERR;
      } else if (it->second.device->streaming && !it->second.device->queued.empty()) {
        const Device& d = *it->second.device;
        if (!paced_ || due_ns(d) <= now) {
          fds[i].revents = POLLIN;
        } else if (timeout_ms > 0) {
          wake = std::min(wake, due_ns(d));  // paced: wake when its frame is due, not later
        }
      }
      ready += fds[i].revents != 0;
    }
  }
  if (ready == 0 && timeout_ms > 0)
    std::this_thread::sleep_until(std::chrono::steady_clock::time_point(std::chrono::nanoseconds(wake)));
  return ready;
}

std::vector<ConnectedCamera> FakeV4l2::list() {
  std::lock_guard lock(mutex_);
  std::vector<ConnectedCamera> out;
  int port = 1;
  for (const auto& [node, d] : nodes_) {
    out.push_back({d->spec.vendor, d->spec.product, d->spec.serial, "1-" + std::to_string(port++), node});
  }
  return out;
}

bool FakeV4l2::wait_for_change(int timeout_ms) {
  {
    std::lock_guard lock(mutex_);
    if (changed_) {
      changed_ = false;
      return true;
    }
  }
  if (timeout_ms > 0) std::this_thread::sleep_for(std::chrono::milliseconds(std::min(timeout_ms, 5)));
  return false;
}

}  // namespace vodom::test
