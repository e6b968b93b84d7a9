// Profile definitions.
#include "core/params.h"

#include <stdexcept>

namespace vodom {

Params Params::seed() { return Params{}; }

Params Params::standard() {
  Params p;
  p.profile = "default";
  p.reference = Reference::keyframe;
  // One pyramid per image, shared by every step: its depth is the temporal one.
  p.temporal = LkParams{3, 11, 10, 0.01, 1e9, 1e-4};
  // Stereo refinement starts from the disparity search, so few levels suffice.
  p.stereo = LkParams{1, 11, 15, 0.02, 1e9, 1e-4};
  return p;
}

Params Params::from_profile(const std::string& name) {
  if (name == "seed") return seed();
  if (name == "default") return standard();
  throw std::invalid_argument("unknown profile '" + name + "' (known: default, seed)");
}

}  // namespace vodom
