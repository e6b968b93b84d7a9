# drivers: everything that turns the world into StereoFrames (recorded
# sequences, the synthetic renderer; cameras come here too).
add_library(vodom_drivers
  recorded.cpp
  source_spec.cpp
  stereo_pairing.cpp
  synthetic.cpp)
add_library(vodom::drivers ALIAS vodom_drivers)
target_link_libraries(vodom_drivers
  PUBLIC vodom_core opencv_imgcodecs
  PRIVATE vodom_warnings)
