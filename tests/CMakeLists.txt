# Tests: GoogleTest through CTest. Unit tests mirror the source folders;
# sequence tests render their own reduced-size sequences.
find_package(GTest REQUIRED)
include(GoogleTest)

add_library(vodom_test_support STATIC support/test_support.cpp support/fake_v4l2.cpp)
target_include_directories(vodom_test_support PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(vodom_test_support PUBLIC vodom_drivers GTest::gtest PRIVATE vodom_warnings)
target_compile_definitions(vodom_test_support PRIVATE
  VODOM_SHARED_DATA_DEFAULT="${PROJECT_SOURCE_DIR}/../shared/data"
  VODOM_BINARY_DIR="${CMAKE_RUNTIME_OUTPUT_DIRECTORY}")

function(vodom_test name)
  add_executable(${name} ${ARGN})
  target_link_libraries(${name} PRIVATE vodom_test_support vodom_drivers GTest::gtest_main vodom_warnings)
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 900)
endfunction()

vodom_test(test_core
  core/test_calibrate.cpp
  core/test_calibration.cpp
  core/test_features.cpp
  core/test_geometry_fit.cpp
  core/test_image.cpp
  core/test_metrics.cpp
  core/test_motion.cpp
  core/test_odometer.cpp
  core/test_trajectory.cpp)
vodom_test(test_drivers
  drivers/test_recorded.cpp
  drivers/test_stereo_pairing.cpp
  drivers/test_synthetic.cpp
  drivers/test_v4l2.cpp)
vodom_test(test_sequences sequences/test_seed_profile.cpp sequences/test_default_profile.cpp)
vodom_test(test_cli cli/test_eval_cli.cpp cli/test_calibrate_cli.cpp cli/test_align_cli.cpp)
add_dependencies(test_cli vodom)
target_link_libraries(test_cli PRIVATE nlohmann_json::nlohmann_json)

vodom_test(test_daemon daemon/daemon_harness.cpp daemon/test_vodomd.cpp daemon/test_journal.cpp daemon/test_packaging.cpp
  daemon/test_camera_pipeline.cpp)
target_compile_definitions(test_daemon PRIVATE VODOM_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
add_dependencies(test_daemon vodomd)
target_link_libraries(test_daemon PRIVATE vodom_daemon nlohmann_json::nlohmann_json)
vodom_test(test_proto proto/test_protocol.cpp)
target_link_libraries(test_proto PRIVATE vodom_proto)
