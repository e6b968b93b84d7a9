# Tests: GoogleTest through CTest. Unit tests mirror the source folders;
# sequence tests render their own reduced-size sequences.
find_package(GTest REQUIRED)
include(GoogleTest)

add_library(vodom_test_support STATIC support/test_support.cpp support/fake_v4l2.cpp support/accuracy.cpp)
target_include_directories(vodom_test_support PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(vodom_test_support PUBLIC vodom_drivers GTest::gtest PRIVATE vodom_warnings)
target_compile_definitions(vodom_test_support PRIVATE
  VODOM_SHARED_DATA_DEFAULT="${PROJECT_SOURCE_DIR}/../shared/data"
  VODOM_BINARY_DIR="${CMAKE_RUNTIME_OUTPUT_DIRECTORY}")

# vodom_test(NAME LABEL [RUN_SERIAL] sources...): LABEL is `unit` for the
# suites of one folder's code (also run under the sanitizers), `cli` for the
# command-line tool, `sequences` for the long runs on rendered and recorded
# sequences. RUN_SERIAL: its tests run with no other test beside them (they
# replay in real time and hold work to the rig's pace).
function(vodom_test name label)
  cmake_parse_arguments(PARSE_ARGV 2 arg "RUN_SERIAL" "" "")
  add_executable(${name} ${arg_UNPARSED_ARGUMENTS})
  target_link_libraries(${name} PRIVATE vodom_test_support vodom_drivers GTest::gtest_main vodom_warnings)
  set(serial)
  if(arg_RUN_SERIAL)
    set(serial RUN_SERIAL TRUE)
  endif()
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 120 PROPERTIES TIMEOUT 900 LABELS ${label} ${serial})
endfunction()

vodom_test(test_core unit
  core/test_calibrate.cpp
  core/test_calibration.cpp
  core/test_features.cpp
  core/test_geometry_fit.cpp
  core/test_image.cpp
  core/test_keyframe_parts.cpp
  core/test_metrics.cpp
  core/test_motion.cpp
  core/test_odometer.cpp
  core/test_pose_graph.cpp
  core/test_rows.cpp)
vodom_test(test_drivers unit
  drivers/test_recorded.cpp
  drivers/test_stereo_pairing.cpp
  drivers/test_synthetic.cpp
  drivers/test_trajectory_file.cpp
  drivers/test_v4l2.cpp)
vodom_test(test_sequences sequences sequences/test_accuracy.cpp)
vodom_test(test_cli cli cli/test_eval_cli.cpp cli/test_calibrate_cli.cpp cli/test_align_cli.cpp cli/test_help_cli.cpp
  cli/test_register_cli.cpp)
add_dependencies(test_cli vodom vodom-register)
target_link_libraries(test_cli PRIVATE nlohmann_json::nlohmann_json)

vodom_test(test_daemon unit daemon/daemon_harness.cpp daemon/test_vodomd.cpp daemon/test_journal.cpp daemon/test_packaging.cpp
  daemon/test_time_and_site.cpp daemon/test_status_page.cpp
  daemon/test_camera_pipeline.cpp daemon/test_disk_trouble.cpp daemon/test_report.cpp)
target_compile_definitions(test_daemon PRIVATE VODOM_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
  VODOM_TEST_OUTPUT_DIR="${CMAKE_BINARY_DIR}/Testing")
add_dependencies(test_daemon vodomd vodom)
target_link_libraries(test_daemon PRIVATE vodom_daemon nlohmann_json::nlohmann_json)
# The slow loop: vodomd, vodom register and its feedback together over a
# rendered walk (a minute; not under the sanitizers, which vodom-register
# is not built with).
# A registration must fit between two stations of a real-time replay: with
# a Release build, a browser and the registration tests beside it, station 5
# came 10 frames late.
vodom_test(test_slow_loop sequences RUN_SERIAL daemon/daemon_harness.cpp daemon/test_slow_loop.cpp)
target_compile_definitions(test_slow_loop PRIVATE VODOM_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
  VODOM_TEST_OUTPUT_DIR="${CMAKE_BINARY_DIR}/Testing")
add_dependencies(test_slow_loop vodomd vodom vodom-register)
target_link_libraries(test_slow_loop PRIVATE vodom_daemon nlohmann_json::nlohmann_json)
vodom_test(test_register unit register/test_registration.cpp)
target_link_libraries(test_register PRIVATE vodom_register)
vodom_test(test_proto unit proto/test_protocol.cpp)
target_link_libraries(test_proto PRIVATE vodom_proto)

# The Debian package, installed with apt, started and upgraded (needs root;
# skips without it, or where vodom is installed already).
add_test(NAME Package.InstallsStartsAndUpgradesKeepingConfigAndJournal
  COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/package/install.sh ${CMAKE_BINARY_DIR})
set_tests_properties(Package.InstallsStartsAndUpgradesKeepingConfigAndJournal PROPERTIES
  LABELS package SKIP_RETURN_CODE 77 TIMEOUT 900)

# vodomd for minutes or hours on the fake cameras, with clients at random
# (tests/soak/soak.cpp; scripts/soak runs it for hours). The suite runs ten
# minutes of it and judges: no growth after the warm-up.
add_executable(vodom-soak soak/soak.cpp daemon/daemon_harness.cpp)
target_link_libraries(vodom-soak PRIVATE vodom_service vodom_test_support nlohmann_json::nlohmann_json vodom_warnings)
add_test(NAME Soak.TenMinutesOfClientsAndDropoutsWithoutGrowth COMMAND vodom-soak --minutes 10 --measure-s 30 --warmup-s 300)
# A high cost makes ctest start it first, beside the others, not after them.
set_tests_properties(Soak.TenMinutesOfClientsAndDropoutsWithoutGrowth PROPERTIES LABELS soak TIMEOUT 1500 COST 10000)
