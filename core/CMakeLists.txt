# core: the odometer itself. Pure functions and value types on OpenCV and Eigen;
# no threads, no clocks, no logging. Files are touched only by the explicit load/save functions.
add_library(vodom_core
  bundle_adjustment.cpp
  calibrate.cpp
  calibration.cpp
  features.cpp
  geometry_fit.cpp
  image.cpp
  metrics.cpp
  motion.cpp
  odometer.cpp
  params.cpp
  remap.cpp
  pointcloud.cpp
  precision.cpp
  stereo_motion.cpp
  trajectory.cpp)
add_library(vodom::core ALIAS vodom_core)
target_include_directories(vodom_core PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(vodom_core
  PUBLIC opencv_core opencv_imgproc opencv_video opencv_calib3d opencv_features2d Eigen3::Eigen
  PRIVATE vodom_warnings)
