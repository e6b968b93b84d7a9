# register: laser scans registered from the odometer's poses (vodom register).
# Open3D does the ICP and the pose graph; only this folder links it, so that
# vodomd and the box's package stay without it (docs/architecture.md).

find_package(Open3D REQUIRED GLOBAL)  # GLOBAL: the tests link the static library too

add_library(vodom_register STATIC registration.cpp)
target_link_libraries(vodom_register PUBLIC vodom_core PRIVATE Open3D::Open3D vodom_warnings)

add_executable(vodom-register vodom_register.cpp)
target_link_libraries(vodom-register PRIVATE vodom_register vodom_drivers Boost::program_options nlohmann_json::nlohmann_json vodom_warnings)
