# The README demo: the bundled synthetic room (rendered on the fly, nothing to download), RGB-D,
# through the real pipeline - ORB front end -> NeRF on the CPU backend + TSDF - in realtime at
# 30 fps, 20 s of further NeRF training, then evaluation along the exact ground truth and
# report.html. A few minutes on 2 cores.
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
  - plugin: tsdf_map
    name: tsdf
    params: {voxel_size: 0.02, truncation: 0.08}
pipeline:
  mode: realtime
  pace: dataset
  keyframe_queue: 4
  on_full: drop
  train_after_s: 20
evaluation:
  render_stride: 12
  render_scale: 0.5
  save_renders: 4
  progress_at_s: [2, 5, 10, 20]
output:
  dir: runs/orbeez_synthetic
