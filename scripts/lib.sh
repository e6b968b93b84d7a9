# Shared by scripts/test, scripts/demo and friends: install what is missing
# from Debian's packages, configure and build. Source it; do not run it.
set -euo pipefail

VODOM_ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VODOM_BUILD="${VODOM_BUILD:-$VODOM_ROOT/build}"

VODOM_PACKAGES=(
  build-essential cmake pkg-config
  libopencv-dev libeigen3-dev
  libboost-dev libboost-program-options-dev
  nlohmann-json3-dev
  libgtest-dev
  libsystemd-dev
  libusb-1.0-0-dev  # camera identity and hotplug
  libopen3d-dev  # vodom register: ICP and the pose graph (not in vodomd)
  clang libclang-rt-14-dev  # the parser fuzzer
  systemd  # systemd-analyze verify of the unit
  file  # cpack -G DEB finds the programs to strip with it
  opencv-doc  # real chessboard pairs for the calibration tests
  chromium  # the status page, tested in a real headless browser
)

vodom_install_deps() {
  local missing=()
  for p in "${VODOM_PACKAGES[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
  done
  [ ${#missing[@]} -eq 0 ] && return 0
  echo "==> installing Debian packages: ${missing[*]}"
  local sudo=""
  if [ "$(id -u)" -ne 0 ]; then
    command -v sudo >/dev/null || { echo "error: need root (or sudo) to install: ${missing[*]}" >&2; exit 1; }
    sudo=sudo
  fi
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${missing[@]}"
}

vodom_build() {
  local werror=OFF
  [ "${CI:-}" = "true" ] && werror=ON
  echo "==> configuring in $VODOM_BUILD"
  cmake -S "$VODOM_ROOT" -B "$VODOM_BUILD" -DCMAKE_BUILD_TYPE="${CMAKE_BUILD_TYPE:-RelWithDebInfo}" \
    -DVODOM_WERROR="${VODOM_WERROR:-$werror}" ${VODOM_CMAKE_ARGS:-} >/dev/null
  echo "==> building (-j2)"
  cmake --build "$VODOM_BUILD" -j2
}

# The unit suites (and the programs they start) built with AddressSanitizer
# and UndefinedBehaviorSanitizer, into their own folder.
VODOM_SANITIZE_BUILD="${VODOM_SANITIZE_BUILD:-$VODOM_ROOT/build-sanitize}"
VODOM_SANITIZE_TARGETS=(test_core test_proto test_drivers test_daemon test_register vodomd vodom)

vodom_build_sanitized() {
  local werror=OFF
  [ "${CI:-}" = "true" ] && werror=ON
  echo "==> configuring in $VODOM_SANITIZE_BUILD (address;undefined)"
  # -O1 with line tables: what the sanitizers need for useful reports, at
  # about half the compile time of an optimised build with full debug info.
  cmake -S "$VODOM_ROOT" -B "$VODOM_SANITIZE_BUILD" -DCMAKE_BUILD_TYPE=Sanitize \
    -DCMAKE_CXX_FLAGS_SANITIZE="-O1 -g1" -DVODOM_SANITIZE="address;undefined" \
    -DVODOM_WERROR="${VODOM_WERROR:-$werror}" >/dev/null
  echo "==> building the unit suites with the sanitizers (-j2)"
  cmake --build "$VODOM_SANITIZE_BUILD" -j2 --target "${VODOM_SANITIZE_TARGETS[@]}"
}
