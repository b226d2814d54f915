#!/usr/bin/env bash
# One command from a fresh Debian 12 machine to a tested build: installs dependencies, builds with
# warnings as errors, and runs the whole test suite (unit, plugin, integration; gpu tests skip
# without a device). Real datasets are read from ORBEEZ_DATA_DIR (default ../shared/data);
# tests that need one skip with a message when it is absent.
set -euo pipefail
cd "$(dirname "$0")/.."
start=$(date +%s)
# chromium: the report test renders report.html headless; ffmpeg: the render test checks the MP4
# (both tests skip where the tool is missing).
ORBEEZ_EXTRA_PACKAGES="${ORBEEZ_EXTRA_PACKAGES:-chromium ffmpeg}" scripts/setup.sh -DORBEEZ_WERROR=ON -DORBEEZ_BUILD_TESTS=ON
cd build
ctest -j"${ORBEEZ_JOBS:-2}" --output-on-failure --timeout 600 "$@"
echo "orbeez tests: passed in $(( $(date +%s) - start )) s (build included)"
