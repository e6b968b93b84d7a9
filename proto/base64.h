// Base64 (RFC 4648, with padding) for binary payloads in replies, such as
// the JPEG of `view`. Written here because Boost offers it only in
// implementation namespaces (beast::detail).
#pragma once

#include <optional>
#include <string>
#include <vector>

namespace vodom::proto {

std::string base64_encode(const std::vector<unsigned char>& data);
// Empty on a character outside the alphabet.
std::optional<std::vector<unsigned char>> base64_decode(const std::string& text);

}  // namespace vodom::proto
