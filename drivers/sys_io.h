// The kernel calls camera capture makes, behind one small interface: the real
// one goes straight to the system calls, tests put a fake V4L2 device behind
// it and run the capture code unchanged.
#pragma once

#include <poll.h>
#include <sys/types.h>

#include <cstddef>

namespace vodom {

class SysIo {
 public:
  virtual ~SysIo() = default;
  // Same contracts as the system calls: -1 (or MAP_FAILED) and errno on failure.
  virtual int open(const char* path, int flags) = 0;
  virtual int close(int fd) = 0;
  virtual int ioctl(int fd, unsigned long request, void* arg) = 0;
  virtual void* mmap(void* address, std::size_t length, int protection, int flags, int fd, off_t offset) = 0;
  virtual int munmap(void* address, std::size_t length) = 0;
  virtual int poll(pollfd* fds, nfds_t count, int timeout_ms) = 0;
};

// The process's real system calls (ioctl retried on EINTR).
SysIo& system_io();

}  // namespace vodom
