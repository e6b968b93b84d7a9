# daemon: the programs. `vodom` is the command-line tool, a thin main over
# core and drivers.

add_library(vodom_report STATIC report.cpp plot.cpp)
target_link_libraries(vodom_report
  PUBLIC vodom_core nlohmann_json::nlohmann_json opencv_imgcodecs
  PRIVATE vodom_warnings)

add_executable(vodom vodom.cpp bench.cpp client.cpp)
target_link_libraries(vodom PRIVATE vodom_drivers vodom_proto vodom_report Boost::program_options Boost::boost Threads::Threads vodom_warnings)
install(TARGETS vodom RUNTIME DESTINATION bin)

find_package(PkgConfig REQUIRED)
pkg_check_modules(SYSTEMD REQUIRED IMPORTED_TARGET libsystemd)

# The status page's files, built in (cmake/embed.cmake).
set(VODOM_WWW index.html vodom.css vodom.js)
list(TRANSFORM VODOM_WWW PREPEND ${CMAKE_CURRENT_SOURCE_DIR}/www/ OUTPUT_VARIABLE VODOM_WWW_PATHS)
list(JOIN VODOM_WWW "," VODOM_WWW_LIST)
add_custom_command(
  OUTPUT ${CMAKE_CURRENT_BINARY_DIR}/www_assets.cpp
  COMMAND ${CMAKE_COMMAND} -DDIR=${CMAKE_CURRENT_SOURCE_DIR}/www -DOUT=${CMAKE_CURRENT_BINARY_DIR}/www_assets.cpp
          -DFILES=${VODOM_WWW_LIST} -P ${PROJECT_SOURCE_DIR}/cmake/embed.cmake
  DEPENDS ${VODOM_WWW_PATHS} ${PROJECT_SOURCE_DIR}/cmake/embed.cmake
  COMMENT "Embedding the status page"
  VERBATIM)

add_library(vodom_daemon STATIC config.cpp history.cpp http.cpp journal.cpp log.cpp notify.cpp pipeline.cpp server.cpp state.cpp
  ${CMAKE_CURRENT_BINARY_DIR}/www_assets.cpp)
target_link_libraries(vodom_daemon
  PUBLIC vodom_core vodom_drivers vodom_proto vodom_report Boost::boost Threads::Threads opencv_imgcodecs
  PRIVATE vodom_warnings)

# The service as a function (vodomd.h), for its main and the soak test.
add_library(vodom_service STATIC vodomd.cpp)
target_compile_definitions(vodom_service PRIVATE VODOM_VERSION="${PROJECT_VERSION}")
target_link_libraries(vodom_service PUBLIC vodom_daemon PRIVATE Boost::program_options PkgConfig::SYSTEMD vodom_warnings)
add_executable(vodomd vodomd_main.cpp)
target_link_libraries(vodomd PRIVATE vodom_service vodom_warnings)
install(TARGETS vodomd RUNTIME DESTINATION sbin)
