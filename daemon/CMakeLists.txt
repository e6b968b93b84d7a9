# daemon: the programs. `vodom` is the command-line tool, a thin main over
# core and drivers.

add_library(vodom_report STATIC report.cpp plot.cpp)
target_link_libraries(vodom_report
  PUBLIC vodom_core nlohmann_json::nlohmann_json opencv_imgcodecs
  PRIVATE vodom_warnings)

add_executable(vodom vodom.cpp)
target_link_libraries(vodom PRIVATE vodom_drivers vodom_report Boost::program_options vodom_warnings)
install(TARGETS vodom RUNTIME DESTINATION bin)
