# core: the odometer itself. Pure functions and value types on OpenCV and Eigen;
# no threads of its own (OpenCV's parallel loops only), no clocks, no logging.
# Files are touched only by the calibration's explicit load/save functions.
add_library(vodom_core
  bundle_adjustment.cpp
  calibrate.cpp
  calibration.cpp
  features.cpp
  frame_to_frame.cpp
  geometry_fit.cpp
  image.cpp
  keyframe_odometer.cpp
  metrics.cpp
  motion.cpp
  place.cpp
  pose_graph.cpp
  precision.cpp
  profile.cpp
  remap.cpp
  rows.cpp
  stereo_motion.cpp)
add_library(vodom::core ALIAS vodom_core)
# Its Eigen instantiations (the pose graph's sparse matrices among them) stay
# inside the programs that link it: exported, they would take the place of
# Open3D's own, built with other settings, in vodom-register's programs
# (a free of memory Open3D's code had allocated, under AddressSanitizer).
set_target_properties(vodom_core PROPERTIES CXX_VISIBILITY_PRESET hidden VISIBILITY_INLINES_HIDDEN ON)
target_include_directories(vodom_core PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(vodom_core
  PUBLIC opencv_core opencv_imgproc opencv_video opencv_calib3d opencv_features2d Eigen3::Eigen
  PRIVATE vodom_warnings)
