#!/usr/bin/env bash
# Installs what Orbeez needs from Debian 12's packages (only what is missing), then configures
# and builds it in ./build. Safe to run again: apt is skipped when everything is present and the
# build is incremental (ccache makes rebuilds cheap).
#   scripts/setup.sh [extra cmake -D options...]
set -euo pipefail
cd "$(dirname "$0")/.."

packages=(
  build-essential cmake ccache pkg-config
  libeigen3-dev
  libopencv-core-dev libopencv-imgproc-dev libopencv-imgcodecs-dev libopencv-features2d-dev libopencv-calib3d-dev
  libceres-dev libopengv-dev
  libopenvdb-dev libboost-iostreams-dev libboost-filesystem-dev
  libspdlog-dev libyaml-cpp-dev libcli11-dev nlohmann-json3-dev
  libgtest-dev libgmock-dev libbenchmark-dev
)
# Extra packages a caller needs beyond the build (scripts/test.sh: chromium, for the check that
# report.html renders in a headless browser).
read -r -a extra <<< "${ORBEEZ_EXTRA_PACKAGES:-}"
packages+=("${extra[@]}")
missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if ((${#missing[@]})); then
  echo "orbeez setup: installing ${#missing[@]} missing packages: ${missing[*]}"
  sudo_cmd=()
  if [ "$(id -u)" -ne 0 ]; then sudo_cmd=(sudo); fi
  "${sudo_cmd[@]}" apt-get update -qq
  DEBIAN_FRONTEND=noninteractive "${sudo_cmd[@]}" apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi

jobs=${ORBEEZ_JOBS:-2}
cmake -S . -B build -DCMAKE_BUILD_TYPE=Release "$@" > build.configure.log 2>&1 || { cat build.configure.log; exit 1; }
cmake --build build -j"$jobs"
