# proto: the wire format only (request parsing, reply building). No sockets.
add_library(vodom_proto base64.cpp protocol.cpp)
add_library(vodom::proto ALIAS vodom_proto)
target_include_directories(vodom_proto PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(vodom_proto PUBLIC nlohmann_json::nlohmann_json PRIVATE vodom_warnings)

# A libFuzzer target for the parser, when the compiler is clang.
if(CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
  add_executable(fuzz_request fuzz_request.cpp protocol.cpp)
  target_include_directories(fuzz_request PRIVATE ${PROJECT_SOURCE_DIR})
  target_link_libraries(fuzz_request PRIVATE nlohmann_json::nlohmann_json)
  target_compile_options(fuzz_request PRIVATE -fsanitize=fuzzer,address,undefined)
  target_link_options(fuzz_request PRIVATE -fsanitize=fuzzer,address,undefined)
endif()
