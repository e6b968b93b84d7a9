// Source specification parsing.
#include "drivers/source_spec.h"

#include <cstdio>

#include "drivers/recorded.h"
#include "drivers/synthetic.h"

namespace vodom {

std::optional<cv::Size> parse_image_size(const std::string& text) {
  int w = 0, h = 0;
  char x = 0, extra = 0;
  if (std::sscanf(text.c_str(), "%d%c%d%c", &w, &x, &h, &extra) != 3 || (x != 'x' && x != 'X') || w < 16 ||
      h < 16) {
    return std::nullopt;
  }
  return cv::Size(w, h);
}

std::unique_ptr<FrameSource> open_source_spec(const std::string& spec, cv::Size synthetic_size) {
  if (spec == "v4l2") {
    throw SourceError(
        "source v4l2: camera capture is not available in this build; use a sequence folder or "
        "synthetic:SCENARIO");
  }
  const std::string prefix = "synthetic:";
  if (spec.rfind(prefix, 0) == 0) {
    synth::SynthOptions o;
    o.scenario = spec.substr(prefix.size());
    o.rig.size = synthetic_size;
    try {
      return std::make_unique<synth::SyntheticSource>(o);
    } catch (const std::invalid_argument& e) {
      throw SourceError(std::string("source ") + spec + ": " + e.what());
    }
  }
  return open_sequence(spec);
}

}  // namespace vodom
