# README demo: the bundled synthetic sequence (rendered on the fly, nothing to download)
# -> replay_frontend (ground-truth poses) -> points_map, evaluated along the ground truth.
dataset:
  format: synthetic
  sensor: rgbd
  synthetic: {seed: 7, frames: 120, width: 320, height: 240, path: orbit}
frontend:
  plugin: replay_frontend
  params: {keyframe_every: 10, keyframe_distance: 0.15, keyframe_angle_deg: 10}
maps:
  - plugin: points_map
    name: points
    params: {voxel_size: 0.03}
pipeline:
  mode: sequential
evaluation:
  render_stride: 10
  save_renders: 4
output:
  dir: runs/demo
