// Which cameras are connected, by stable identity (USB vendor, product and
// serial number), and where their video nodes are right now. Device numbers
// change with boot order and replugs; serial numbers do not.
#pragma once

#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

namespace vodom {

struct ConnectedCamera {
  std::uint16_t vendor = 0, product = 0;
  std::string serial;
  std::string usb_path;    // "bus-port.port", as in /sys/bus/usb/devices
  std::string video_node;  // the capture node, /dev/videoN
};

// How the configuration names a camera: by serial (optionally with vendor and
// product), or by a /dev/v4l/by-id path.
struct CameraSelector {
  std::string serial;
  std::optional<std::uint16_t> vendor, product;
  std::string by_id;

  bool matches(const ConnectedCamera& camera) const;
  std::string describe() const;
};

class CameraDirectory {
 public:
  virtual ~CameraDirectory() = default;
  virtual std::vector<ConnectedCamera> list() = 0;
  // Waits up to `timeout_ms` for hotplug events; true when a camera arrived or
  // left since the last call (duplicates and unpaired events are harmless:
  // callers look at list() again).
  virtual bool wait_for_change(int timeout_ms) = 0;
};

// "SERIAL", "VID:PID:SERIAL" (hex ids) or a path ("/dev/v4l/by-id/..."); throws
// std::invalid_argument on an empty or malformed text.
CameraSelector parse_camera_selector(const std::string& text);

// The video node `selector` names now, if its camera is connected.
std::optional<std::string> resolve(CameraDirectory& directory, const CameraSelector& selector);

// libusb enumeration and hotplug; sysfs maps a USB device to its video node.
// Without libusb hotplug support it falls back to polling list().
std::unique_ptr<CameraDirectory> usb_camera_directory();

// "vid:pid" in hex, e.g. "2bdf:0001".
std::string usb_id_text(std::uint16_t vendor, std::uint16_t product);

}  // namespace vodom
