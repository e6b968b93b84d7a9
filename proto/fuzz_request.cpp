// libFuzzer entry point: any bytes as a request line must give a request or
// an error, and every reply must serialise.
#include <cstddef>
#include <cstdint>
#include <string_view>

#include "proto/protocol.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string_view line(reinterpret_cast<const char*>(data), size);
  const vodom::proto::ParseResult result = vodom::proto::parse_request(line);
  if (const auto* e = std::get_if<vodom::proto::Error>(&result)) {
    (void)vodom::proto::to_line(vodom::proto::error_reply(*e));
  } else {
    const auto& r = std::get<vodom::proto::Request>(result);
    (void)vodom::proto::to_line(vodom::proto::ok_reply("echo", r.id, {{"cmd", vodom::proto::to_string(r.command)}}));
  }
  return 0;
}
