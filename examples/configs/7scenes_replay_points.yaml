# 7-Scenes redkitchen (first 500 frames) with ground-truth poses into a point map: an oracle run
# that measures a map without tracking error.
dataset:
  format: 7scenes
  path: ../../../shared/data/7scenes_redkitchen_a
  sensor: rgbd
  max_frames: 100
frontend:
  plugin: replay_frontend
  params: {keyframe_every: 10}
maps:
  - plugin: points_map
    params: {voxel_size: 0.02}
pipeline:
  mode: sequential
evaluation:
  render_stride: 10
  render_scale: 0.5
output:
  dir: runs/7scenes_replay_points
