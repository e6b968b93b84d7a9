// vodomd as a function: the service's whole life (options, config, journal,
// source, pipeline, API, systemd notifications, SIGTERM) for a main to call.
// vodomd's own main gives it the real cameras; the soak test
// (tests/soak/soak.cpp) the fake V4L2 kernel, so that it measures the
// service exactly as it ships.
#pragma once

#include "drivers/camera_directory.h"
#include "drivers/sys_io.h"

namespace vodom {

// Where `source = v4l2` finds its cameras: both null for the real system
// calls and the libusb directory.
struct CameraSystem {
  SysIo* io = nullptr;
  CameraDirectory* directory = nullptr;
};

// Returns the process's exit code: 0 after a clean stop, 1 on a fatal error,
// 2 on a usage or config error.
int vodomd_main(int argc, char** argv, const CameraSystem& cameras = {});

}  // namespace vodom
