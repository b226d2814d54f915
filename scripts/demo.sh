#!/usr/bin/env bash
# One command from a fresh Debian 12 machine to results: installs dependencies, builds, and runs
# the main job on the bundled synthetic sequence (generated on the fly; nothing to download).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
build/bin/orbeez run examples/configs/demo.yaml "$@"
