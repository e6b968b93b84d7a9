// Profile definitions.
#include "core/params.h"

#include <stdexcept>

namespace vodom {

Params Params::seed() { return Params{}; }

Params Params::from_profile(const std::string& name) {
  if (name == "seed") return seed();
  throw std::invalid_argument("unknown profile '" + name + "' (known: seed)");
}

}  // namespace vodom
