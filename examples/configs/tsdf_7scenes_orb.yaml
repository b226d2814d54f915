# 7-Scenes redkitchen (first 500 frames) with the ORB front end (RGB-D, as orb_7scenes_rgbd.yaml)
# feeding the OpenVDB TSDF: its keyframes are integrated at the tracked poses, and every pose
# correction of local BA de-integrates the keyframe at its old pose and integrates it at the new one
# (metrics: map_tsdf_map_reintegrated_keyframes). Renders along every ground-truth pose, aligned to
# the estimated trajectory, give Depth L1 and hit fraction. Compare
# `--set maps.0.params.keep_keyframes=false`, which drops keyframes after integration so that the
# corrections cannot be applied (one warning).
dataset:
  format: 7scenes
  path: ../../../shared/data/7scenes_redkitchen_a
  sensor: rgbd
frontend:
  plugin: orb_frontend
  params: {sensor: rgbd, features: 1000}
maps:
  - plugin: tsdf_map
    params: {voxel_size: 0.02, truncation: 0.08}
pipeline:
  mode: sequential
  # Steps after each keyframe until the map is idle (a step integrates one keyframe or moves one
  # corrected one; with 1, new keyframes come first and the corrections never get their turn).
  map_steps_per_keyframe: 1000
evaluation:
  render_stride: 1
  render_scale: 0.5
output:
  dir: runs/tsdf_7scenes_orb
