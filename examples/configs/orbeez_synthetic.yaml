# The README demo: the bundled synthetic room (rendered on the fly, nothing to download), RGB-D,
# through the real pipeline - ORB front end -> NeRF on the CPU backend + TSDF - in realtime at
# 30 fps, 40 s of further map training, then evaluation along the exact ground truth and
# report.html. About 2 minutes on 2 idle cores (`scripts/demo.sh`).
dataset:
  format: synthetic
  sensor: rgbd
  synthetic: {seed: 7, frames: 240, width: 320, height: 240, fps: 30, path: orbit}
frontend:
  plugin: orb_frontend
  params: {sensor: rgbd}
maps:
  - plugin: nerf_map
    name: nerf
    compute: {plugin: gpu_cpu}
    # 32 k samples per step (default 256 k): on 2 CPU cores that is ~10 steps/s instead of ~1,
    # which a NeRF trained for under a minute needs more than large batches.
    params: {samples_per_step: 32768}
  - plugin: tsdf_map
    name: tsdf
    params: {voxel_size: 0.02, truncation: 0.08}
pipeline:
  mode: realtime
  pace: dataset
  # Deep enough that a NeRF step on the CPU (tenths of a second) never makes tracking withhold a
  # keyframe; the paper's drop rule still applies when a map falls this far behind.
  keyframe_queue: 32
  on_full: drop
  train_after_s: 40
evaluation:
  render_stride: 12
  render_scale: 0.5
  save_renders: 4
  progress_at_s: [5, 10, 20, 40]
output:
  dir: runs/orbeez_synthetic
