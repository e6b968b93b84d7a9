// Base64 encoding and decoding.
#include "proto/base64.h"

#include <cstdint>
#include <string_view>

namespace vodom::proto {
namespace {
constexpr char kTable[] = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
}

std::string base64_encode(const std::vector<unsigned char>& data) {
  std::string out;
  out.reserve((data.size() + 2) / 3 * 4);
  for (std::size_t i = 0; i < data.size(); i += 3) {
    const std::uint32_t b = (static_cast<std::uint32_t>(data[i]) << 16) |
                            (i + 1 < data.size() ? static_cast<std::uint32_t>(data[i + 1]) << 8 : 0u) |
                            (i + 2 < data.size() ? static_cast<std::uint32_t>(data[i + 2]) : 0u);
    out += kTable[(b >> 18) & 63];
    out += kTable[(b >> 12) & 63];
    out += i + 1 < data.size() ? kTable[(b >> 6) & 63] : '=';
    out += i + 2 < data.size() ? kTable[b & 63] : '=';
  }
  return out;
}

std::optional<std::vector<unsigned char>> base64_decode(const std::string& text) {
  std::vector<unsigned char> out;
  out.reserve(text.size() / 4 * 3);
  std::uint32_t value = 0;
  int bits = -8;
  for (const char ch : text) {
    if (ch == '=') break;
    const std::string_view table(kTable, 64);
    const auto p = table.find(ch);
    if (p == std::string_view::npos) return std::nullopt;
    value = (value << 6) | static_cast<std::uint32_t>(p);
    bits += 6;
    if (bits >= 0) {
      out.push_back(static_cast<unsigned char>((value >> bits) & 0xFF));
      bits -= 8;
    }
  }
  return out;
}

}  // namespace vodom::proto
