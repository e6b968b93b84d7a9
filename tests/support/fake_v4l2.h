// A fake V4L2 kernel behind SysIo, and a fake USB camera directory: enough of
// the V4L2 contract (QUERYCAP, ENUM_FMT/FRAMESIZES/FRAMEINTERVALS, S_FMT,
// S_PARM, controls, REQBUFS, QUERYBUF, mmap, QBUF/DQBUF with time stamps and
// sequence numbers, STREAMON/OFF, poll, ENODEV after an unplug) for the real
// capture code to run unchanged.
#pragma once

#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <opencv2/core.hpp>
#include <set>
#include <string>
#include <vector>

#include "drivers/camera_directory.h"
#include "drivers/sys_io.h"

namespace vodom::test {

struct FakeFormat {
  std::uint32_t fourcc;
  std::vector<cv::Size> sizes;
  std::vector<double> fps{60.0};
};

struct FakeCameraSpec {
  std::string serial = "CAM0";
  std::uint16_t vendor = 0x2bdf, product = 0x0001;
  std::vector<FakeFormat> formats;
  std::int64_t phase_ns = 0;  // time stamp offset of this camera's frames
  // Sequence numbers skipped after these frames (drops in the driver).
  std::set<std::int64_t> drop_after;
  // The 8-bit image at a slot (GREY only): the scene at that instant, the
  // same for every camera, counted at the fps from the first camera plugged
  // (a camera plugged in later, or again, starts at the current slot). The
  // test pattern of the camera's own sequence number when unset.
  std::function<cv::Mat(std::int64_t)> image;
};

class FakeV4l2 final : public SysIo, public CameraDirectory {
 public:
  // Plugs a camera in at `node` (e.g. "/dev/video0").
  void plug(const std::string& node, FakeCameraSpec spec);
  // Pulls it out: its open descriptors get ENODEV and POLLERR from now on.
  void unplug(const std::string& node);
  // Pulls it out after it has delivered `frames` more frames.
  void unplug_after(const std::string& node, int frames);

  // The pattern of frame `sequence` at `size`, as a camera would deliver it in GREY.
  static cv::Mat pattern(cv::Size size, std::int64_t sequence);

  // Paced: each camera delivers at its frame rate on the monotonic clock and
  // stamps frames with it, as real ones do; a reader that falls behind finds
  // the frames it missed dropped (the sequence jumps). Unpaced (the default):
  // a frame at once on every DQBUF, stamped on a clock of its own. Unpaced,
  // a camera's clock advances with its reads, so a camera plugged in while
  // another streams lines up with it only if the test controls the reads;
  // where a capture thread reads, pace the cameras.
  void set_paced(bool paced);

  int open_descriptors() const;
  int mapped_buffers() const;
  std::int32_t control(const std::string& node, std::uint32_t id) const;

  // SysIo
  int open(const char* path, int flags) override;
  int close(int fd) override;
  int ioctl(int fd, unsigned long request, void* arg) override;
  void* mmap(void* address, std::size_t length, int protection, int flags, int fd, off_t offset) override;
  int munmap(void* address, std::size_t length) override;
  int poll(pollfd* fds, nfds_t count, int timeout_ms) override;

  // CameraDirectory
  std::vector<ConnectedCamera> list() override;
  bool wait_for_change(int timeout_ms) override;

 private:
  struct Device {
    FakeCameraSpec spec;
    bool plugged = true;
    int unplug_countdown = -1;
    std::map<std::uint32_t, std::int32_t> controls;
    // Streaming state of the one descriptor that owns the buffers.
    std::uint32_t fourcc = 0;
    cv::Size size;
    double fps = 60;
    std::vector<std::vector<unsigned char>> buffers;
    std::vector<int> queued;  // buffer indices, in order
    bool streaming = false;
    std::int64_t sequence = 0;
    // Frame slots of the common clock before this device was plugged in: all
    // devices stamp frames on one time line, as the kernel's monotonic clock does.
    std::int64_t slot_base = 0;
  };
  struct Descriptor {
    std::shared_ptr<Device> device;
  };
  int fail(int error) const;
  void fill(Device& d, std::size_t index, std::uint32_t& used);
  // The device's next frame on the common time line, nanoseconds from slot 0.
  static std::int64_t slot_ns(const Device& d);
  // Paced: when the device's next frame is due, monotonic nanoseconds.
  std::int64_t due_ns(const Device& d) const;

  mutable std::mutex mutex_;
  std::map<std::string, std::shared_ptr<Device>> nodes_;
  std::map<int, Descriptor> fds_;
  std::map<void*, std::size_t> mapped_;
  int next_fd_ = 1000;
  bool changed_ = false;
  bool paced_ = false;
  std::int64_t origin_ns_ = 0;  // paced: when slot 0 was due
};

}  // namespace vodom::test
