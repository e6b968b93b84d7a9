// The live stereo source: two V4L2 cameras, pairing, and the per-camera state machine.
#include "drivers/stereo_cameras.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <sstream>

namespace vodom {

const char* to_string(CameraState state) {
  switch (state) {
    case CameraState::absent:
      return "absent";
    case CameraState::streaming:
      return "streaming";
    case CameraState::gone:
      return "gone";
  }
  return "unknown";
}

namespace {

std::int64_t steady_ns() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(
             std::chrono::steady_clock::now().time_since_epoch())
      .count();
}

std::string connected_text(CameraDirectory& directory) {
  std::ostringstream out;
  const auto cameras = directory.list();
  if (cameras.empty()) return "no camera is connected";
  out << "connected:";
  for (const ConnectedCamera& c : cameras) {
    out << " serial " << (c.serial.empty() ? "(none)" : c.serial) << " (" << usb_id_text(c.vendor, c.product)
        << ") at " << c.video_node << ";";
  }
  std::string s = out.str();
  s.pop_back();
  return s;
}

}  // namespace

StereoCameraSource::StereoCameraSource(StereoCameraOptions options, SysIo& io, CameraDirectory& directory,
                                       Clock clock)
    : options_(std::move(options)),
      io_(io),
      directory_(directory),
      clock_(clock ? std::move(clock) : Clock(steady_ns)),
      pairer_(options_.tolerance_ns > 0
                  ? options_.tolerance_ns
                  : static_cast<std::int64_t>(0.5e9 / std::max(1.0, options_.left.settings.fps))) {
  slots_[0].spec = options_.left;
  slots_[1].spec = options_.right;
  for (Slot& slot : slots_) {
    slot.status.name = slot.spec.name;
    slot.status.identity = slot.spec.selector.describe();
    slot.backoff_ms = options_.backoff_initial_ms;
    const std::optional<std::string> found = resolve(directory_, slot.spec.selector);
    if (!found) {
      warn(slot.spec.name + " camera (" + slot.status.identity + ") is not connected; " +
           connected_text(directory_) + "; waiting for it");
      continue;
    }
    // At start a camera that cannot do its settings is a configuration error.
    const std::string node = *found;
    try {
      slot.camera = std::make_unique<V4l2Camera>(io_, node, slot.spec.settings);
    } catch (const CameraConfigError& e) {
      throw CameraConfigError(slot.spec.name + " camera (" + slot.status.identity + "): " + e.what());
    } catch (const std::exception& e) {
      slot.status.last_error = e.what();
      warn(slot.spec.name + " camera: " + e.what());
      slot.retry_at_ns = clock_() + 1'000'000LL * slot.backoff_ms;
      continue;
    }
    slot.status.state = CameraState::streaming;
    slot.status.device = node;
    ++slot.status.opens;
    slot.last_frame_ns = clock_();
  }
}

StereoCameraSource::~StereoCameraSource() = default;

std::string StereoCameraSource::describe() const {
  return "cameras: left " + slots_[0].status.identity + ", right " + slots_[1].status.identity;
}

bool StereoCameraSource::cameras_ok() const {
  return slots_[0].status.state == CameraState::streaming && slots_[1].status.state == CameraState::streaming;
}

std::vector<CameraStatus> StereoCameraSource::status() const {
  std::vector<CameraStatus> out;
  for (const Slot& slot : slots_) {
    CameraStatus s = slot.status;
    s.frames = slot.frames_before + (slot.camera ? slot.camera->stats().frames : 0);
    s.dropped = slot.dropped_before + (slot.camera ? slot.camera->stats().dropped : 0);
    if (slot.camera) {
      std::ostringstream f;
      f << slot.camera->fourcc() << " " << slot.camera->size().width << "x" << slot.camera->size().height
        << " @ " << slot.camera->fps() << " fps";
      s.format = f.str();
    }
    out.push_back(std::move(s));
  }
  return out;
}

std::unique_ptr<StereoCameraSource> StereoCameraSource::open(StereoCameraOptions options) {
  auto directory = usb_camera_directory();
  auto source = std::make_unique<StereoCameraSource>(std::move(options), system_io(), *directory);
  source->owned_directory_ = std::move(directory);
  return source;
}

std::string StereoCameraSource::summary() const {
  std::ostringstream out;
  for (const CameraStatus& s : status()) {
    out << s.name << " " << to_string(s.state) << (s.device.empty() ? "" : " " + s.device) << " (" << s.frames
        << " frames, " << s.dropped << " dropped, opened " << s.opens << "x); ";
  }
  const PairingStats& p = pairer_.stats();
  out << "pairs " << p.pairs << ", unpaired " << p.dropped_left << "/" << p.dropped_right << ", skew "
      << 1e-6 * p.mean_abs_skew_ns << " ms";
  return out.str();
}

void StereoCameraSource::lose(Slot& slot, const std::string& why) {
  if (slot.camera) {
    slot.frames_before += slot.camera->stats().frames;
    slot.dropped_before += slot.camera->stats().dropped;
  }
  slot.camera.reset();  // stops streaming, unmaps the buffers, closes the node
  slot.status.state = CameraState::gone;
  slot.status.device.clear();
  slot.status.last_error = why;
  slot.backoff_ms = options_.backoff_initial_ms;
  slot.retry_at_ns = clock_() + 1'000'000LL * slot.backoff_ms;
  pairer_.flush();
  pending_.clear();
  gap_ = true;
  warn(slot.spec.name + " camera lost: " + why);
}

void StereoCameraSource::service(Slot& slot, bool directory_changed) {
  if (slot.camera) return;
  const std::int64_t now = clock_();
  if (now < slot.retry_at_ns && !directory_changed) return;
  const std::optional<std::string> node = resolve(directory_, slot.spec.selector);
  auto back_off = [&] {
    slot.retry_at_ns = now + 1'000'000LL * slot.backoff_ms;
    slot.backoff_ms = std::min(options_.backoff_max_ms, 2 * slot.backoff_ms);
  };
  if (!node) {
    back_off();
    return;
  }
  try {
    slot.camera = std::make_unique<V4l2Camera>(io_, *node, slot.spec.settings);
  } catch (const std::exception& e) {
    if (slot.status.last_error != e.what()) warn(slot.spec.name + " camera: " + e.what());
    slot.status.last_error = e.what();
    back_off();
    return;
  }
  slot.status.state = CameraState::streaming;
  slot.status.device = *node;
  ++slot.status.opens;
  slot.last_frame_ns = now;
  slot.backoff_ms = options_.backoff_initial_ms;
  pairer_.flush();
  pending_.clear();
  gap_ = true;
  warn(slot.spec.name + " camera back at " + *node);
}

void StereoCameraSource::poll_cameras(int timeout_ms, std::vector<StereoPair>& out) {
  pollfd fds[2];
  int which[2];
  nfds_t n = 0;
  for (int i = 0; i < 2; ++i) {
    if (!slots_[i].camera) continue;
    fds[n] = {slots_[i].camera->fd(), POLLIN, 0};
    which[n++] = i;
  }
  if (n == 0) return;
  if (io_.poll(fds, n, timeout_ms) < 0) return;
  const std::int64_t now = clock_();
  const auto period_ns = static_cast<std::int64_t>(1e9 / std::max(1.0, options_.left.settings.fps));
  for (nfds_t k = 0; k < n; ++k) {
    Slot& slot = slots_[which[k]];
    if (!slot.camera) continue;
    if (fds[k].revents != 0) {
      try {
        GrabResult g = slot.camera->grab(0);
        if (g.status == GrabResult::Status::frame) {
          slot.last_frame_ns = now;
          auto pairs =
              which[k] == 0 ? pairer_.push_left(std::move(g.image)) : pairer_.push_right(std::move(g.image));
          for (auto& p : pairs) out.push_back(std::move(p));
        }
      } catch (const CameraGone& e) {
        lose(slot, e.what());
        continue;
      } catch (const std::exception& e) {
        lose(slot, e.what());
        continue;
      }
    }
    if (now - slot.last_frame_ns > options_.gone_after_periods * period_ns + 200'000'000LL) {
      lose(slot, "no frame for " + std::to_string((now - slot.last_frame_ns) / 1'000'000) + " ms");
    }
  }
}

std::optional<StereoFrame> StereoCameraSource::next() {
  const auto period_ms = static_cast<int>(std::ceil(1e3 / std::max(1.0, options_.left.settings.fps)));
  const std::int64_t deadline = clock_() + 1'000'000LL * std::max(100, 4 * period_ms);
  while (pending_.empty()) {
    const bool changed = directory_.wait_for_change(0);
    for (Slot& slot : slots_) service(slot, changed);
    const std::int64_t now = clock_();
    if (now >= deadline) return std::nullopt;
    const int remaining_ms = static_cast<int>((deadline - now) / 1'000'000) + 1;
    if (cameras_ok()) {
      std::vector<StereoPair> pairs;
      poll_cameras(std::min(remaining_ms, 2 * period_ms), pairs);
      for (auto& p : pairs) pending_.push_back(std::move(p));
    } else {
      // Drain what a single camera delivers (so that it is not taken for
      // stalled), and wait for the other to come back.
      std::vector<StereoPair> ignored;
      poll_cameras(0, ignored);
      pairer_.flush();
      directory_.wait_for_change(std::min(remaining_ms, 50));
    }
  }
  StereoPair p = std::move(pending_.front());
  pending_.pop_front();
  StereoFrame frame;
  frame.index = index_++;
  frame.t_ns = p.left.t_ns;
  frame.t_ns_right = p.right.t_ns;
  frame.left = std::move(p.left.image);
  frame.right = std::move(p.right.image);
  frame.discontinuity = gap_;
  gap_ = false;
  return frame;
}

std::string camera_report(SysIo& io, CameraDirectory& directory) {
  std::ostringstream out;
  const auto cameras = directory.list();
  if (cameras.empty()) return "no USB camera with a video node is connected\n";
  for (const ConnectedCamera& c : cameras) {
    out << "camera serial " << (c.serial.empty() ? "(none)" : c.serial) << "  id "
        << usb_id_text(c.vendor, c.product) << "  usb " << c.usb_path << "  " << c.video_node << "\n";
    out << "  config: "
        << (c.serial.empty() ? c.video_node : usb_id_text(c.vendor, c.product) + ":" + c.serial) << "\n";
    try {
      const CameraInfo info = query_camera(io, c.video_node);
      out << "  " << info.card << " (" << info.driver << ", " << info.bus_info << ")\n";
      for (const FormatInfo& f : info.formats) {
        out << "  " << f.fourcc << " (" << f.description << "):";
        for (const FormatInfo::Size& s : f.sizes) {
          out << " " << s.size.width << "x" << s.size.height;
          if (!s.fps.empty()) {
            out << "@";
            for (std::size_t i = 0; i < s.fps.size(); ++i)
              out << (i ? "/" : "") << std::round(s.fps[i] * 10) / 10;
          }
        }
        out << "\n";
      }
      for (const ControlInfo& k : info.controls) {
        out << "  control " << k.name << " = " << k.value << " (" << k.minimum << ".." << k.maximum
            << ", default " << k.default_value << ")\n";
      }
    } catch (const std::exception& e) {
      out << "  cannot query: " << e.what() << "\n";
    }
  }
  return out.str();
}

}  // namespace vodom
