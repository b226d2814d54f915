# 7-Scenes redkitchen (first 500 frames) with ground-truth poses into the OpenVDB TSDF map: every
# frame is a keyframe and is integrated (2 cm voxels, 8 cm truncation); renders along every
# ground-truth pose at 320x240 give Depth L1 and hit fraction. The mesh is maps/tsdf_map/mesh.ply.
# min_weight 1.5 (about three views at 2 m with the default weights (1 m / depth)) keeps surfaces
# that few frames saw out of the renders and the mesh, as Open3D's tensor grid drops voxels seen
# fewer than 3 times: Depth L1 2.79 -> 2.77 cm, hits 0.9993 -> 0.9986 (README).
dataset:
  format: 7scenes
  path: ../../../shared/data/7scenes_redkitchen_a
  sensor: rgbd
frontend:
  plugin: replay_frontend
  params: {keyframe_every: 1}
maps:
  - plugin: tsdf_map
    params: {voxel_size: 0.02, truncation: 0.08, min_weight: 1.5}
pipeline:
  mode: sequential
  map_steps_per_keyframe: 1
evaluation:
  render_stride: 1
  render_scale: 0.5
output:
  dir: runs/tsdf_7scenes_replay
