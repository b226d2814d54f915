# The README demo: the bundled synthetic room (rendered on the fly, nothing to download), RGB-D,
# through the real pipeline - ORB front end -> NeRF on the CPU backend + TSDF - in realtime at
# 30 fps, 60 s of further map training, then evaluation along the exact ground truth and
# report.html. About 1.5 minutes on 2 idle cores (`scripts/demo.sh`).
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
    params:
      # 32 k samples per step (default 256 k): on 2 CPU cores that is ~10 steps/s instead of ~1,
      # which a NeRF trained for under a minute needs more than large batches.
      samples_per_step: 32768
      # 2^17 hash rows per level (default 2^19) and no occupied cells beyond the points seen so far:
      # 526 -> 879 steps in the same run time.
      log2_table_size: 17
      clip_to_content: true
      # The camera circles inside a 6 x 3 x 5 m room: the box fixed on the first keyframes' points
      # held only the wall they saw (a 4 m cube; the far side of the orbit rendered nothing). The
      # cameras' view sphere holds the room: 15.4 -> 22.6 dB, Depth L1 0.76 -> 0.22 m (nerf_map README).
      bounds_view_sphere: true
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
  # 60 s since the renders got faster (SDK 1.6 render_rays_readout, 24 Dec 2026): 97 -> 74 s in
  # all at 40 s; at 60 s 94 s in all and 21.3 -> 23.4 dB, Depth L1 0.29 -> 0.19 m (one run each).
  train_after_s: 60
evaluation:
  render_stride: 12
  render_scale: 0.5
  save_renders: 4
  progress_at_s: [5, 10, 20, 40, 60]
output:
  dir: runs/orbeez_synthetic
