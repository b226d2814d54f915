#!/usr/bin/env bash
# Installs the whole project from a build tree into a temporary prefix, builds examples/ against
# that installed SDK as a third party would (its own CMake project, nothing from the source or
# build tree), and checks that the installed host loads both the standalone plugins and its own
# installed ones.
#
#   install_and_build_examples.sh <build dir> <source dir>
set -euo pipefail

build_dir=$(cd "$1" && pwd)
source_dir=$(cd "$2" && pwd)

# Canonical paths: the host prints plugin paths canonicalised, and they are compared below.
prefix=$(cd "$(mktemp -d "${TMPDIR:-/tmp}/orbeez-install.XXXXXX")" && pwd -P)
work=$(cd "$(mktemp -d "${TMPDIR:-/tmp}/orbeez-examples.XXXXXX")" && pwd -P)
trap 'rm -rf "$prefix" "$work"' EXIT

fail() {
  echo "FAIL: $*" >&2
  exit 1
}

launcher=()
if command -v ccache > /dev/null; then launcher=(-DCMAKE_CXX_COMPILER_LAUNCHER=ccache); fi

# Everything with an install rule must be built first; usually a no-op after the normal build.
echo "== building $build_dir"
cmake --build "$build_dir" -j2

echo "== installing into $prefix"
if ! cmake --install "$build_dir" --prefix "$prefix" > "$work/install.log"; then
  cat "$work/install.log"
  fail "install"
fi

[[ -x "$prefix/bin/orbeez" ]] || fail "no bin/orbeez in the install"
[[ -f "$prefix/include/orbeez/sdk/orbeez_sdk.h" ]] || fail "SDK headers not installed"
config=$(find "$prefix" -name orbeez_sdkConfig.cmake | head -n 1)
[[ -n "$config" ]] || fail "orbeez_sdkConfig.cmake not installed"
# The package version is the headers' (find_package(orbeez_sdk 1.4) must accept an SDK 1.4).
major=$(sed -n 's/^#define ORBEEZ_SDK_VERSION_MAJOR \([0-9]*\)$/\1/p' "$prefix/include/orbeez/sdk/version.h")
minor=$(sed -n 's/^#define ORBEEZ_SDK_VERSION_MINOR \([0-9]*\)$/\1/p' "$prefix/include/orbeez/sdk/version.h")
[[ -n "$major" && -n "$minor" ]] || fail "no SDK version in the installed version.h"
grep -q "set(PACKAGE_VERSION \"$major.$minor.0\")" "$(dirname "$config")/orbeez_sdkConfigVersion.cmake" \
  || fail "orbeez_sdkConfigVersion.cmake does not say the headers' version $major.$minor"
# The SDK boundary: only SDK headers are public, nothing of the framework.
extra_headers=$(find "$prefix/include" -type f ! -path "$prefix/include/orbeez/sdk/*")
[[ -z "$extra_headers" ]] || fail "headers outside orbeez/sdk installed: $extra_headers"
# Our own plugins go where the host looks for them relative to its executable.
for plugin in replay_frontend points_map; do
  [[ -f "$prefix/lib/orbeez/plugins/orbeez_$plugin.so" ]] \
    || fail "orbeez_$plugin.so not in $prefix/lib/orbeez/plugins"
done

echo "== building examples/ standalone against the installed SDK"
plugins_out="$work/out/plugins"
# No package registry: the SDK must come from the prefix given, never from the build tree.
cmake -S "$source_dir/examples" -B "$work/build" -DCMAKE_BUILD_TYPE=Release \
  -DCMAKE_PREFIX_PATH="$prefix" -DCMAKE_FIND_USE_PACKAGE_REGISTRY=OFF \
  -DORBEEZ_PLUGIN_OUTPUT_DIR="$plugins_out" "${launcher[@]}"
sdk_dir=$(sed -n 's/^orbeez_sdk_DIR:PATH=//p' "$work/build/CMakeCache.txt")
[[ "$sdk_dir" == "$prefix"/* ]] || fail "examples found orbeez_sdk at '$sdk_dir', not under $prefix"
cmake --build "$work/build" -j2

for plugin in replay_frontend points_map; do
  [[ -f "$plugins_out/orbeez_$plugin.so" ]] || fail "standalone build made no $plugins_out/orbeez_$plugin.so"
done

# Checks that `orbeez plugins` output ($1) lists both example plugins from folder $2.
check_listing() {
  local listing=$1 folder=$2 plugin
  for plugin in replay_frontend points_map; do
    grep -Eq "^$plugin +.*$folder/orbeez_$plugin\.so\$" <<< "$listing" \
      || fail "'orbeez plugins' does not list $plugin from $folder:"$'\n'"$listing"
  done
}

echo "== installed orbeez with ORBEEZ_PLUGIN_PATH=$plugins_out"
listing=$(ORBEEZ_PLUGIN_PATH="$plugins_out" "$prefix/bin/orbeez" plugins)
echo "$listing"
check_listing "$listing" "$plugins_out"

echo "== installed orbeez with its own plugins"
listing=$(env -u ORBEEZ_PLUGIN_PATH "$prefix/bin/orbeez" plugins)
echo "$listing"
check_listing "$listing" "$prefix/lib/orbeez/plugins"

echo "PASS"
