#!/usr/bin/env bash
# Installs every build and test dependency of rivermap from Debian 12 packages.
# Idempotent: packages already present are left as they are. Must run as root
# (or through sudo) on a machine that has only the stock toolchain.
set -euo pipefail

PACKAGES=(
  # toolchain
  build-essential cmake ninja-build pkg-config git python3
  # middleware: Fast DDS 2.9, Fast CDR, the IDL code generator (Java)
  libfastrtps-dev libfastcdr-dev fastddsgen default-jre-headless
  # math, vision, mapping, collision
  libeigen3-dev libopencv-dev libsuitesparse-dev liboctomap-dev libfcl-dev
  # hardware seams: GPIO, V4L2, GigE cameras (Aravis's .pc also needs libusb)
  libgpiod-dev libv4l-dev libaravis-dev libusb-1.0-0-dev aravis-tools
  # config format (see README: yaml-cpp), MCAP chunk compression
  libyaml-cpp-dev libzstd-dev liblz4-dev
  # tests and benchmarks (Ceres: only the state-estimator benchmark's side-by-side, see README)
  libgtest-dev libgmock-dev googletest libbenchmark-dev libceres-dev
  # fuzzing and sanitizers at full strength (libFuzzer runtime)
  clang libclang-rt-14-dev
  # the socket-confinement test reads sockets with ss as a second witness
  iproute2
)

missing=()
for p in "${PACKAGES[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$p")
  fi
done

if [ ${#missing[@]} -eq 0 ]; then
  echo "setup: all ${#PACKAGES[@]} packages present"
  exit 0
fi

SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
echo "setup: installing ${missing[*]}"
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
