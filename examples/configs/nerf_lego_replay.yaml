# NeRF-synthetic lego with ground-truth poses into nerf_map on the CPU backend: 70 of the 80
# views train the NeRF, the other 10 (every 8th, frames 0, 8, ..., 72) are held out and are the
# frames evaluated (render_stride 8) at 400x400 against the white-background images.
# The held-out views get no pose in `trajectory`, so replay_frontend reports them lost and makes
# no keyframe of them (run from the repository root: the path is relative to it). Make that file once
# (plugins/nerf_map/README.md):
#   build/bin/orbeez run <a points_map run on lego>  ->  trajectory.txt, then drop every 8th pose
#   awk 'NR==1 || (NR-2)%8 != 0' runs/nerf/lego_poses/trajectory.txt > runs/nerf/lego_train70.txt
dataset:
  format: nerf
  path: ../../../shared/data/nerf_synthetic_lego
frontend:
  plugin: replay_frontend
  params: {keyframe_every: 1, trajectory: runs/nerf/lego_train70.txt, max_time_offset: 0.001}
maps:
  - plugin: nerf_map
    compute: gpu_cpu
    params:
      aabb: [-1.5, -1.5, -1.5, 1.5, 1.5, 1.5]
      cascades: 1
      background: [1, 1, 1]
      samples_per_step: 65536
pipeline:
  mode: realtime
  pace: max
  keyframe_queue: 128     # every training view reaches the map (no busy-map withholding)
  map_step_ms: 200
  train_after_s: 300
evaluation:
  render_stride: 8
  render_scale: 0.5
  align: none
output:
  dir: runs/nerf_lego_replay
