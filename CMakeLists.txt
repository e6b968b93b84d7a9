cmake_minimum_required(VERSION 3.25)
project(vodom VERSION 0.1.0 LANGUAGES CXX)

# vodom: stereo visual odometry for indoor laser scanners.
# One target per folder; dependencies only point down (daemon -> proto/drivers -> core).

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)

if(PROJECT_IS_TOP_LEVEL AND NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  # A default only when nothing was asked for; never forced.
  set(CMAKE_BUILD_TYPE RelWithDebInfo CACHE STRING "Build type" FORCE)
endif()

option(VODOM_WERROR "Treat warnings as errors" OFF)
set(VODOM_SANITIZE "" CACHE STRING "Sanitizers to build with: address;undefined, or thread")
option(VODOM_BUILD_TESTS "Build the test suite" ON)

set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)
set(CMAKE_LIBRARY_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/lib)
set(CMAKE_ARCHIVE_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/lib)

add_library(vodom_warnings INTERFACE)
if(PROJECT_IS_TOP_LEVEL)
  target_compile_options(vodom_warnings INTERFACE -Wall -Wextra -Wpedantic)
  if(VODOM_WERROR)
    target_compile_options(vodom_warnings INTERFACE -Werror)
  endif()
endif()
if(VODOM_SANITIZE)
  string(REPLACE ";" "," _vodom_san "${VODOM_SANITIZE}")
  add_compile_options(-fsanitize=${_vodom_san} -fno-omit-frame-pointer)
  add_link_options(-fsanitize=${_vodom_san})
  if("undefined" IN_LIST VODOM_SANITIZE)
    # Undefined behaviour stops the program (and fails its test) instead of
    # printing a line that nobody reads.
    add_compile_options(-fno-sanitize-recover=undefined)
    add_link_options(-fno-sanitize-recover=undefined)
  endif()
endif()

find_package(OpenCV 4 REQUIRED COMPONENTS core imgproc imgcodecs video calib3d features2d)
find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(Threads REQUIRED)
find_package(Boost 1.74 REQUIRED COMPONENTS program_options)
find_package(nlohmann_json 3.11 REQUIRED)

add_subdirectory(core)
add_subdirectory(proto)
add_subdirectory(drivers)
add_subdirectory(daemon)
add_subdirectory(register)

if(VODOM_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()

add_subdirectory(systemd)
install(FILES README.md DESTINATION share/doc/vodom)

# `cpack -G DEB` in the build folder makes a package for the mini-PC;
# scripts/package builds it from a Release build (README, "Package"). The
# binaries go in stripped, their debug information into vodom-dbgsym (CPack
# splits it out with objcopy when CPACK_STRIP_FILES is off).
set(CPACK_PACKAGE_NAME vodom)
set(CPACK_PACKAGE_VENDOR "vodom")
set(CPACK_PACKAGE_DESCRIPTION_SUMMARY "stereo visual odometer for indoor laser scanners")
set(CPACK_PACKAGE_CONTACT "vodom maintainers <maintainers@vodom.invalid>")
set(CPACK_PACKAGING_INSTALL_PREFIX /usr)
set(CPACK_DEBIAN_FILE_NAME DEB-DEFAULT)
set(CPACK_DEBIAN_PACKAGE_SHLIBDEPS ON)
set(CPACK_DEBIAN_PACKAGE_SECTION science)
set(CPACK_DEBIAN_DEBUGINFO_PACKAGE ON)
set(CPACK_DEBIAN_PACKAGE_CONTROL_EXTRA "${PROJECT_SOURCE_DIR}/systemd/postinst;${PROJECT_SOURCE_DIR}/systemd/conffiles")
include(CPack)
