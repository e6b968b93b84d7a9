# drivers: everything that turns the world into StereoFrames (cameras,
# recorded sequences, the synthetic renderer), and the files that come with
# them (trajectories, point clouds).
find_package(PkgConfig REQUIRED)
pkg_check_modules(LIBUSB REQUIRED IMPORTED_TARGET libusb-1.0)

add_library(vodom_drivers
  camera_directory.cpp
  point_files.cpp
  recorded.cpp
  source_spec.cpp
  stereo_cameras.cpp
  stereo_pairing.cpp
  synthetic.cpp
  trajectory_file.cpp
  v4l2_camera.cpp)
add_library(vodom::drivers ALIAS vodom_drivers)
target_link_libraries(vodom_drivers
  PUBLIC vodom_core opencv_imgcodecs
  PRIVATE vodom_warnings PkgConfig::LIBUSB)
