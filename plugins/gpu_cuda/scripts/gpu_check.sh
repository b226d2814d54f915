#!/bin/bash
# One bounded device check for gpu_cuda (< 9 minutes on a 16-core machine with one GPU):
# configure + build only what it needs for one architecture, run the gpu-labelled tests (the
# fused-MLP ones first, so a short run still reports them), the benchmark (per-layer and fused
# rows), compute-sanitizer's racecheck/memcheck on the fused kernels where the tool exists, the
# SDK 1.5 step helpers on and off on 7-Scenes (iterations/s and bus traffic per iteration), and
# (if the lego data set is reachable) a short lego run on gpu_cuda for PSNR over training time.
# Everything goes to $OUT/gpu_check.log. Run from the repository root:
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
# timeout with a computed limit that may have run out: skip instead of a bad interval.
bounded() { local t=$1; shift; if [ "$t" -lt 10 ]; then echo "skipped: ${t} s left for it"; return 124; fi; timeout "$t" "$@"; }
min() { echo $(( $1 < $2 ? $1 : $2 )); }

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

step "ctest -L gpu -R Fused (the fused MLP, fused_mlp: true)"
# Half of what is left after the bench's reserve, at most 90 s (the rest of the suite follows).
(cd "$BUILD" && bounded "$(min 90 $(( ($(left) - 110) / 2 )))" ctest -L gpu -R Fused --output-on-failure --timeout 60)
echo "ctest fused rc=$?"

step "ctest -L gpu -E Fused (everything else)"
(cd "$BUILD" && timeout $(( $(left) > 260 ? 150 : $(left) - 110 )) ctest -L gpu -E Fused --output-on-failure --timeout 120)
echo "ctest rc=$?"

step "bench_gpu_cuda"
timeout $(( $(left) > 190 ? 90 : $(left) - 100 )) "$BUILD/bin/bench_gpu_cuda"
echo "bench rc=$?"

step "compute-sanitizer on the fused kernels (shared-memory races, out-of-bounds)"
SAN=$(command -v compute-sanitizer || ls /usr/local/cuda/bin/compute-sanitizer 2>/dev/null)
TEST_BIN="$BUILD/plugins/gpu_cuda/test_gpu_cuda"
if [ -n "$SAN" ] && [ -x "$TEST_BIN" ] && [ "$(left)" -gt 220 ]; then
  # racecheck: missing or misplaced __syncthreads in the fused forward/backward (fp32 and TF32).
  bounded 70 "$SAN" --tool racecheck --racecheck-report hazard --error-exitcode 3 "$TEST_BIN" \
    --gtest_filter='GpuCudaParity.FusedFieldForwardAndBackward:GpuCudaParity.FusedFieldForwardAndBackwardOnTensorCores' 2>&1 | tail -25
  echo "racecheck rc=${PIPESTATUS[0]}"
  # memcheck: tails (1, 127, 129, 0 samples) and the input-gradient path.
  bounded 50 "$SAN" --tool memcheck --error-exitcode 3 "$TEST_BIN" \
    --gtest_filter='GpuCudaParity.FusedFieldTailsAndZeroSamples:GpuCudaParity.FusedInputGradientsAndRayGradients' 2>&1 | tail -25
  echo "memcheck rc=${PIPESTATUS[0]}"
else
  echo "skipped (compute-sanitizer: '${SAN:-not found}', $(left) s left)"
fi

step "SDK 1.5 step helpers on gpu_cuda: on vs off (7-Scenes, 500 sequential iterations)"
SEVEN="$ROOT/../shared/data/7scenes_redkitchen_a"
if [ -d "$SEVEN" ] && [ "$(left)" -gt 160 ]; then
  for HELPERS in true false; do
    RUN="$OUT/helpers_$HELPERS"
    bounded "$(min 45 $(( ($(left) - 100) / 2 )))" "$BUILD/bin/orbeez" run "$ROOT/examples/configs/nerf_7scenes_replay.yaml" \
      --set maps.0.compute=gpu_cuda --set dataset.path="$SEVEN" --set dataset.max_frames=100 \
      --set pipeline.mode=sequential --set pipeline.map_steps_per_keyframe=20 --set pipeline.train_after_steps=300 \
      --set evaluation.render_stride=100 --set maps.0.params.step_helpers_on_backend=$HELPERS \
      --set output.dir="$RUN" > "$OUT/helpers_$HELPERS.log" 2>&1
    echo "step_helpers_on_backend=$HELPERS rc=$?"
    # Iterations per second and what crossed the bus per iteration (metrics.json, one key a line).
    grep -E '"map_nerf_map_(iterations|iterations_per_s|step_s|compute_[a-z_]+|training_helpers_on_host|psnr_db)"' \
      "$RUN/metrics.json" 2>/dev/null | tr -d ' ,'
  done
else
  echo "skipped (no $SEVEN or too little time left: $(left) s)"
fi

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
