#!/usr/bin/env bash
# One command from a fresh Debian 12 machine to results: installs dependencies, builds, and runs
# the main job on the bundled synthetic sequence (generated on the fly; nothing to download):
# the real pipeline, ORB front end -> NeRF on the CPU backend + TSDF, in realtime, then
# evaluation and report.html (its path is the last line printed). `examples/configs/demo.yaml`
# is the one-minute install check (ground-truth poses into a point map).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
build/bin/orbeez run examples/configs/orbeez_synthetic.yaml "$@"
