#!/usr/bin/env bash
# Cross-builds rivermap and its tests for the flight board (aarch64) and runs
# the tests under user-mode QEMU. One command: `tools/aarch64/aarch64.sh`.
#
#   aarch64.sh [all]        sysroot, build, test (every test of the release suite)
#   aarch64.sh sysroot      install the cross toolchain and QEMU (root), and
#                           unpack the arm64 packages into the sysroot
#   aarch64.sh build [TARGET...]   configure and build build/aarch64
#   aarch64.sh test [CTEST ARGS]   ctest in build/aarch64, each program under QEMU
#   aarch64.sh ci           sysroot, then only the CI subset (CI_TARGETS below)
#                           in build/aarch64-ci, and its tests: CI's time
#                           budget has no room for the whole cross build
#   aarch64.sh insn [FILE]  instructions per mission-second, per module (see
#                           tools/aarch64/insn_count.c)
#
# The sysroot is build/aarch64-sysroot (RIVERMAP_AARCH64_SYSROOT overrides it).
# It is assembled from Debian 12's arm64 packages, fetched by name with
# `apt-get download` and unpacked with `dpkg -x`: co-installing them through
# multiarch is not possible (liboctomap-dev:arm64 and liboctomap-dev:amd64
# both own /usr/share/octomap/octomap-config.cmake).
set -euo pipefail
cd "$(dirname "$0")/../.."
ROOT="$(pwd)"
JOBS="${RIVERMAP_JOBS:-2}"
SYSROOT="${RIVERMAP_AARCH64_SYSROOT:-$ROOT/build/aarch64-sysroot}"
BUILD="$ROOT/build/aarch64"
DEBS="$ROOT/build/aarch64-debs"

# What the build links and includes (tools/setup.sh's list, for arm64). Ceres
# is left out: only a benchmark uses it, and it is optional. libopencv-dev is
# needed whole: its CMake package checks that every module's library exists.
ARM64_PACKAGES=(
  libc6-dev libstdc++-12-dev
  libfastrtps-dev libfastcdr-dev
  libeigen3-dev libsuitesparse-dev liboctomap-dev libfcl-dev
  libopencv-dev
  libgpiod-dev libv4l-dev libaravis-dev libusb-1.0-0-dev
  libyaml-cpp-dev libzstd-dev liblz4-dev
  libgtest-dev libgmock-dev googletest libbenchmark-dev
)
HOST_PACKAGES=(crossbuild-essential-arm64 qemu-user-static qemu-user)

# What CI cross-builds and runs under QEMU: the VO's NEON twin against the
# portable code, the replay scheduler and the flight runtime, DDS on the
# loopback, the velocity-limits module (its steps run the local map and the
# FCL check), and the instruction counter's known answer.
CI_TARGETS=(stereo_vo_simd_test runtime_test flight_test dds_test velocity_limits_test
            insn_count_probe rivermap_qemu_socket_shim)

as_root() { if [ "$(id -u)" -eq 0 ]; then "$@"; else sudo "$@"; fi; }

sysroot() {
  bash tools/setup.sh   # the host side: fastddsgen, cmake, ninja
  local missing=()
  for p in "${HOST_PACKAGES[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
  done
  # apt must know the arm64 package lists to resolve and download by name;
  # nothing arm64 is installed on the host.
  local update=0
  if ! dpkg --print-foreign-architectures | grep -qx arm64; then
    as_root dpkg --add-architecture arm64
    update=1
  fi
  if [ ${#missing[@]} -gt 0 ] || [ "$update" -eq 1 ]; then
    export DEBIAN_FRONTEND=noninteractive
    as_root apt-get update -qq
    [ ${#missing[@]} -eq 0 ] || as_root apt-get install -y -qq --no-install-recommends "${missing[@]}"
  fi
  if [ -f "$SYSROOT/.rivermap-packages" ] &&
     [ "$(cat "$SYSROOT/.rivermap-packages")" = "${ARM64_PACKAGES[*]}" ]; then
    echo "aarch64: sysroot $SYSROOT is up to date"
    return 0
  fi

  # The closure of Depends (and Pre-Depends) for arm64. Names without an
  # architecture are foreign (host tools: left out) or arch-independent
  # (headers such as Eigen's: kept when they are -dev packages or googletest).
  local wanted=() p
  for p in "${ARM64_PACKAGES[@]}"; do wanted+=("$p:arm64"); done
  local closure
  closure=$(apt-cache depends --recurse --no-recommends --no-suggests --no-conflicts \
              --no-breaks --no-replaces --no-enhances "${wanted[@]}" | grep -v '^[ <]' | sort -u)
  local fetch=() info
  for p in $closure; do
    case "$p" in
      *:arm64) fetch+=("$p") ;;
      *-dev|googletest)
        # Read whole, not piped into grep -q: under pipefail, grep leaving
        # early makes apt-cache die of SIGPIPE now and then, and the package
        # (Eigen's headers, once) silently dropped out.
        info=$(apt-cache show --no-all-versions "$p")
        if [[ "$info" == *$'\nArchitecture: all'* ]]; then fetch+=("$p"); fi ;;
    esac
  done
  # What the build cannot do without, checked by name.
  for p in libeigen3-dev googletest; do
    [[ " ${fetch[*]} " == *" $p "* ]] || { echo "aarch64: $p is not in the package closure" >&2; return 1; }
  done
  echo "aarch64: fetching ${#fetch[@]} packages"
  mkdir -p "$DEBS"
  rm -f "$DEBS"/*.deb
  (cd "$DEBS" && apt-get download -qq "${fetch[@]}" 2>&1 | grep -v '^W: Download is performed unsandboxed' || true)
  local got
  got=$(find "$DEBS" -name '*.deb' | wc -l)
  [ "$got" -eq "${#fetch[@]}" ] || { echo "aarch64: downloaded $got of ${#fetch[@]} packages" >&2; return 1; }

  rm -rf "$SYSROOT"
  mkdir -p "$SYSROOT"
  local d
  for d in "$DEBS"/*.deb; do dpkg -x "$d" "$SYSROOT"; done
  # Absolute symlinks (libm.so -> /lib/aarch64-linux-gnu/libm.so.6) would
  # point into the host: make them relative, inside the sysroot.
  local link target
  while IFS= read -r link; do
    target=$(readlink "$link")
    ln -sfn "$(realpath -m --relative-to="$(dirname "$link")" "$SYSROOT$target")" "$link"
  done < <(find "$SYSROOT" -type l -lname '/*')
  # BLAS and LAPACK reach their users through update-alternatives, which
  # dpkg -x does not run: pick the implementation the host has chosen (the
  # same family on both architectures), else the first one unpacked.
  local lib arch_dir host_family pick
  arch_dir="$SYSROOT/usr/lib/aarch64-linux-gnu"
  for lib in libblas.so.3 liblapack.so.3; do
    [ -e "$arch_dir/$lib" ] && continue
    host_family=$(basename "$(dirname "$(readlink -f "/usr/lib/$(cc -dumpmachine)/$lib" 2>/dev/null || echo /none/none)")")
    pick="$arch_dir/$host_family/$lib"
    [ -e "$pick" ] || pick=$(find "$arch_dir" -mindepth 2 -maxdepth 2 -name "$lib" | sort | sed -n 1p)
    [ -n "$pick" ] || { echo "aarch64: no $lib in the sysroot" >&2; return 1; }
    ln -sfn "${pick#"$arch_dir"/}" "$arch_dir/$lib"
    echo "aarch64: $lib -> ${pick#"$arch_dir"/}"
  done
  # Debian's CMake package files name their files by absolute /usr paths:
  # root them at the sysroot, wherever the build puts it.
  find "$SYSROOT/usr" -name '*.cmake' -type f -print0 |
    xargs -0 -r sed -i -E 's@(["; ])/usr([/"; ])@\1${CMAKE_SYSROOT}/usr\2@g'
  rm -rf "$SYSROOT/usr/share/doc" "$SYSROOT/usr/share/man" "$SYSROOT/usr/share/locale"
  echo "${ARM64_PACKAGES[*]}" > "$SYSROOT/.rivermap-packages"
  echo "aarch64: sysroot $SYSROOT ($(du -sh "$SYSROOT" | cut -f1)) from ${#fetch[@]} packages"
}

# The instruction counter is a plugin of the host's QEMU: built by the host
# compiler, outside the cross build, which tests it (insn_count_test.sh).
PLUGIN="$ROOT/build/aarch64-host/libinsn_count.so"
plugin() {
  mkdir -p "$(dirname "$PLUGIN")"
  cc -std=c11 -O2 -Wall -Wextra -Werror -shared -fPIC -fvisibility=hidden \
     -o "$PLUGIN" "$ROOT/tools/aarch64/insn_count.c"
}

configure() {
  [ -f "$SYSROOT/.rivermap-packages" ] || { echo "aarch64: no sysroot; run: $0 sysroot" >&2; return 1; }
  plugin
  cmake -S "$ROOT" -B "$BUILD" -G Ninja -DCMAKE_BUILD_TYPE=Release \
    -DCMAKE_TOOLCHAIN_FILE="$ROOT/platform/aarch64/toolchain.cmake" \
    -DRIVERMAP_AARCH64_SYSROOT="$SYSROOT" -DRIVERMAP_INSN_PLUGIN="$PLUGIN" >/dev/null
}

build() {
  configure
  if [ $# -gt 0 ]; then
    cmake --build "$BUILD" -j "$JOBS" --target "$@"
  else
    cmake --build "$BUILD" -j "$JOBS"
  fi
}

run_tests() {
  # QEMU runs each test program; the loopback DDS, shared memory and the
  # threads are the guest's own. Every test's timeout is 10x its native one
  # (RIVERMAP_TIMEOUT_SCALE), and the timing-sensitive tests allow for
  # emulation (RIVERMAP_SLOW_TESTS).
  QEMU_LD_PREFIX="$SYSROOT" ctest --test-dir "$BUILD" -j "$JOBS" --output-on-failure "$@"
}

case "${1:-all}" in
  all) sysroot; build; run_tests ;;
  ci)
    sysroot
    # A tree of its own, so that what runs is the subset also where the whole
    # cross build exists.
    BUILD="$ROOT/build/aarch64-ci"
    build "${CI_TARGETS[@]}"
    # Programs not built register one placeholder test each (*_NOT_BUILT);
    # the mission fixture needs the rivermap binary, not in the subset.
    run_tests -E '_NOT_BUILT$|^cli_mission_fixture$'
    ;;
  sysroot) sysroot ;;
  build) shift; build "$@" ;;
  test) shift; run_tests "$@" ;;
  insn) shift; plugin; bash tools/aarch64/insn.sh "$SYSROOT" "$BUILD" "$PLUGIN" "$@" ;;
  *) sed -n '2,14p' "$0" >&2; exit 2 ;;
esac
