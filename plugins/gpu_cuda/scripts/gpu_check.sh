#!/bin/bash
# One bounded device check for gpu_cuda (< 9 minutes on a 16-core machine with one GPU):
# configure + build only what it needs for one architecture, run the gpu-labelled tests, the
# benchmark, and (if the lego data set is reachable) a short lego run on gpu_cuda for PSNR over
# training time. Everything goes to $OUT/gpu_check.log. Run from the repository root:
#   OUT=/some/dir plugins/gpu_cuda/scripts/gpu_check.sh
set -u
OUT=${OUT:-/tmp/gpu_check}
mkdir -p "$OUT"
LOG="$OUT/gpu_check.log"
START=$(date +%s)
exec > >(tee "$LOG") 2>&1
cd "$(dirname "$0")/../../.."
ROOT=$(pwd)
BUILD=${BUILD:-$ROOT/build-gpu}
left() { echo $(( 530 - ($(date +%s) - START) )); }   # seconds left of the 9-minute budget
step() { echo; echo "=== $1 ($(($(date +%s) - START)) s elapsed) ==="; }

step "device"
nvidia-smi --query-gpu=name,compute_cap,memory.total,driver_version --format=csv || echo "nvidia-smi failed"
ARCH=$(nvidia-smi --query-gpu=compute_cap --format=csv,noheader 2>/dev/null | head -1 | tr -d ' .')
ARCH=${ARCH:-90}
echo "CUDA architecture: $ARCH"

step "configure"
timeout 120 cmake -S "$ROOT" -B "$BUILD" -DCMAKE_BUILD_TYPE=Release -DORBEEZ_WERROR=ON \
  -DCMAKE_CUDA_ARCHITECTURES="$ARCH" || { echo "configure FAILED"; exit 1; }

step "build"
TARGETS="gpu_cuda gpu_cpu test_gpu_cuda bench_gpu_cuda orbeez replay_frontend points_map nerf_map"
timeout $(( $(left) - 200 )) cmake --build "$BUILD" -j16 --target $TARGETS || { echo "build FAILED"; exit 1; }

step "ctest -L gpu"
(cd "$BUILD" && timeout $(( $(left) > 260 ? 150 : $(left) - 110 )) ctest -L gpu --output-on-failure --timeout 120)
echo "ctest rc=$?"

step "bench_gpu_cuda"
timeout $(( $(left) > 190 ? 90 : $(left) - 100 )) "$BUILD/bin/bench_gpu_cuda"
echo "bench rc=$?"

step "lego on gpu_cuda (PSNR over training time)"
LEGO="$ROOT/../shared/data/nerf_synthetic_lego"
if [ -d "$LEGO" ] && [ "$(left)" -gt 100 ]; then
  RUN="$OUT/lego_gpu_cuda"
  # The config replays runs/nerf/lego_train70.txt (git-ignored); without it, the ground truth.
  TRAJ=()
  [ -f "$ROOT/runs/nerf/lego_train70.txt" ] || TRAJ=(--set 'frontend.params.trajectory=""')
  timeout $(( $(left) - 20 )) "$BUILD/bin/orbeez" run "$ROOT/examples/configs/nerf_lego_replay.yaml" \
    --set maps.0.compute=gpu_cuda --set pipeline.train_after_s=60 "${TRAJ[@]}" \
    --set "evaluation.progress_at_s=[5,10,20,40,60]" --set output.dir="$RUN" > "$OUT/lego_gpu_cuda.log" 2>&1
  echo "lego rc=$?"
  tail -20 "$OUT/lego_gpu_cuda.log"
  cat "$RUN"/maps/*/progress.csv 2>/dev/null
else
  echo "skipped (no $LEGO or too little time left: $(left) s)"
fi
step "done"
