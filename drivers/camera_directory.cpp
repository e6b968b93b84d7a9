// libusb for enumeration and hotplug events, sysfs for the USB-to-V4L2 link.
#include "drivers/camera_directory.h"

#include <libusb.h>

#include <algorithm>
#include <atomic>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <stdexcept>

namespace vodom {

namespace fs = std::filesystem;

std::string usb_id_text(std::uint16_t vendor, std::uint16_t product) {
  char text[16];
  std::snprintf(text, sizeof text, "%04x:%04x", vendor, product);
  return text;
}

bool CameraSelector::matches(const ConnectedCamera& c) const {
  if (!by_id.empty()) {
    std::error_code ec;
    const fs::path target = fs::canonical(by_id, ec);
    return !ec && target.string() == c.video_node;
  }
  if (serial.empty() || c.serial != serial) return false;
  if (vendor && *vendor != c.vendor) return false;
  if (product && *product != c.product) return false;
  return true;
}

std::string CameraSelector::describe() const {
  if (!by_id.empty()) return by_id;
  std::string s = "serial " + serial;
  if (vendor && product) s += " (" + usb_id_text(*vendor, *product) + ")";
  return s;
}

CameraSelector parse_camera_selector(const std::string& text) {
  CameraSelector s;
  if (text.empty())
    throw std::invalid_argument("no camera named (a serial, VID:PID:SERIAL or a /dev/v4l/by-id path)");
  if (text.front() == '/') {
    s.by_id = text;
    return s;
  }
  const auto first = text.find(':');
  if (first == std::string::npos) {
    s.serial = text;
    return s;
  }
  const auto second = text.find(':', first + 1);
  auto hex = [&](const std::string& part) {
    std::size_t used = 0;
    unsigned long v = 0;
    try {
      v = std::stoul(part, &used, 16);
    } catch (const std::exception&) {
      used = 0;
    }
    if (part.empty() || used != part.size() || v > 0xffff) {
      throw std::invalid_argument("'" + text + "': expected VID:PID:SERIAL with hexadecimal ids");
    }
    return static_cast<std::uint16_t>(v);
  };
  if (second == std::string::npos || second + 1 >= text.size()) {
    throw std::invalid_argument("'" + text + "': expected VID:PID:SERIAL with hexadecimal ids");
  }
  s.vendor = hex(text.substr(0, first));
  s.product = hex(text.substr(first + 1, second - first - 1));
  s.serial = text.substr(second + 1);
  return s;
}

std::optional<std::string> resolve(CameraDirectory& directory, const CameraSelector& selector) {
  if (!selector.by_id.empty()) {
    std::error_code ec;
    const fs::path target = fs::canonical(selector.by_id, ec);
    if (ec) return std::nullopt;
    return target.string();
  }
  for (const ConnectedCamera& c : directory.list()) {
    if (selector.matches(c)) return c.video_node;
  }
  return std::nullopt;
}

namespace {

std::string read_line(const fs::path& p) {
  std::ifstream in(p);
  std::string line;
  std::getline(in, line);
  return line;
}

// The capture node of a USB device: video4linux under one of its interfaces,
// the one with index 0 (UVC cameras also expose a metadata node).
std::string video_node_of(const std::string& usb_path) {
  const fs::path device = fs::path("/sys/bus/usb/devices") / usb_path;
  std::error_code ec;
  std::string best;
  int best_index = 1 << 30;
  for (const auto& iface : fs::directory_iterator(device, ec)) {
    const std::string name = iface.path().filename().string();
    if (name.rfind(usb_path + ":", 0) != 0) continue;
    std::error_code ec2;
    for (const auto& v : fs::directory_iterator(iface.path() / "video4linux", ec2)) {
      const std::string index_text = read_line(v.path() / "index");
      const int index = index_text.empty() ? 0 : std::atoi(index_text.c_str());
      if (index < best_index) {
        best_index = index;
        best = "/dev/" + v.path().filename().string();
      }
    }
  }
  return best;
}

class UsbDirectory final : public CameraDirectory {
 public:
  UsbDirectory() {
    if (libusb_init(&context_) != 0) {
      context_ = nullptr;
      return;
    }
    if (libusb_has_capability(LIBUSB_CAP_HAS_HOTPLUG)) {
      const int r = libusb_hotplug_register_callback(
          context_,
          static_cast<libusb_hotplug_event>(LIBUSB_HOTPLUG_EVENT_DEVICE_ARRIVED |
                                            LIBUSB_HOTPLUG_EVENT_DEVICE_LEFT),
          LIBUSB_HOTPLUG_NO_FLAGS, LIBUSB_HOTPLUG_MATCH_ANY, LIBUSB_HOTPLUG_MATCH_ANY,
          LIBUSB_HOTPLUG_MATCH_ANY, &UsbDirectory::on_event, this, &callback_);
      hotplug_ = r == LIBUSB_SUCCESS;
    }
  }
  ~UsbDirectory() override {
    if (!context_) return;
    if (hotplug_) libusb_hotplug_deregister_callback(context_, callback_);
    libusb_exit(context_);
  }

  std::vector<ConnectedCamera> list() override {
    std::vector<ConnectedCamera> out;
    if (!context_) return out;
    libusb_device** devices = nullptr;
    const ssize_t n = libusb_get_device_list(context_, &devices);
    for (ssize_t i = 0; i < n; ++i) {
      libusb_device* d = devices[i];
      libusb_device_descriptor desc{};
      if (libusb_get_device_descriptor(d, &desc) != 0) continue;
      std::uint8_t ports[8];
      const int depth = libusb_get_port_numbers(d, ports, sizeof ports);
      if (depth <= 0) continue;  // a root hub
      std::string path = std::to_string(libusb_get_bus_number(d)) + "-";
      for (int k = 0; k < depth; ++k) path += (k ? "." : "") + std::to_string(ports[k]);
      const std::string node = video_node_of(path);
      if (node.empty()) continue;  // not a camera
      ConnectedCamera c;
      c.vendor = desc.idVendor;
      c.product = desc.idProduct;
      c.usb_path = path;
      c.video_node = node;
      // The kernel has read the serial already; opening the device for it
      // would need write access to its USB node.
      c.serial = read_line(fs::path("/sys/bus/usb/devices") / path / "serial");
      if (c.serial.empty() && desc.iSerialNumber != 0) {
        libusb_device_handle* h = nullptr;
        if (libusb_open(d, &h) == 0) {
          unsigned char text[128] = {0};
          if (libusb_get_string_descriptor_ascii(h, desc.iSerialNumber, text, sizeof text) > 0) {
            c.serial = reinterpret_cast<const char*>(text);
          }
          libusb_close(h);
        }
      }
      out.push_back(std::move(c));
    }
    if (devices) libusb_free_device_list(devices, 1);
    return out;
  }

  bool wait_for_change(int timeout_ms) override {
    if (context_ && hotplug_) {
      timeval tv{timeout_ms / 1000, (timeout_ms % 1000) * 1000};
      libusb_handle_events_timeout_completed(context_, &tv, nullptr);
      return changed_.exchange(false);
    }
    // No hotplug events: compare the list with the last one.
    std::vector<std::string> now;
    for (const ConnectedCamera& c : list()) now.push_back(c.usb_path + c.video_node);
    std::sort(now.begin(), now.end());
    const bool changed = now != last_;
    last_ = std::move(now);
    return changed;
  }

 private:
  static int LIBUSB_CALL on_event(libusb_context*, libusb_device*, libusb_hotplug_event, void* self) {
    static_cast<UsbDirectory*>(self)->changed_ = true;
    return 0;  // stay registered
  }

  libusb_context* context_ = nullptr;
  libusb_hotplug_callback_handle callback_{};
  bool hotplug_ = false;
  std::atomic<bool> changed_{false};
  std::vector<std::string> last_;
};

}  // namespace

std::unique_ptr<CameraDirectory> usb_camera_directory() { return std::make_unique<UsbDirectory>(); }

}  // namespace vodom
