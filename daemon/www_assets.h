// The status page's files (daemon/www), built into vodomd.
#pragma once

#include <string_view>
#include <vector>

namespace vodom {

struct WebAsset {
  const char* path;  // "/index.html"
  const char* content_type;
  std::string_view body;
};

const std::vector<WebAsset>& web_assets();

}  // namespace vodom
