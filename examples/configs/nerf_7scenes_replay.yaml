# 7-Scenes redkitchen (first 500 frames) with ground-truth poses into nerf_map on the CPU backend:
# a keyframe every 10th frame (50 keyframes, 640x480), colour loss only (no depth supervision);
# replay_frontend's depth-grid points give the scene bounds and seed the occupancy grid and the
# triangulation counters. 300 s of training after tracking, then renders along all 500
# ground-truth poses at 320x240 for PSNR / Depth L1, and the dense cloud (maps/nerf_map/dense.ply).
# Colour only end to end (no depth value reaches the map): add
#   --set frontend.params.sparse_points=triangulated
#   --set "frontend.params.triangulation_intrinsics=[530,530,320,240,640,480]"
#   --set maps.0.params.bounds_view_sphere=true
# (points triangulated from colour at the ground-truth poses; the view-sphere box because they
# start nearer). One run: 23.33 dB, Depth L1 0.190 m, dense cloud 58.7 % within 5 cm (nerf_map
# README, "Colour only, end to end").
dataset:
  format: 7scenes
  path: ../../../shared/data/7scenes_redkitchen_a
  sensor: rgbd
frontend:
  plugin: replay_frontend
  params: {keyframe_every: 10, keyframe_distance: 0, keyframe_angle_deg: 0}
maps:
  - plugin: nerf_map
    compute: gpu_cpu
    params:
      bounds_margin: 0.5    # the first keyframe's points fix the box: leave room for the later views
      # Steps are the first limit on one CPU core: 2^17 hash rows per level (3.4 M parameters, was
      # 2^19 / 12.2 M) and 32 Ki samples a step gave 2.5x the steps in 300 s (242 -> 608, three runs
      # side by side), PSNR 19.98 -> 20.72 dB, Depth L1 0.333 -> 0.241 m (nerf_map README).
      log2_table_size: 17
      samples_per_step: 32768
      depth_weight: 0
      # 7-Scenes' colour and depth images are not registered and the dataset camera (f 585 px) is
      # the depth sensor's; the colour camera's focal length, measured by the photometric
      # consistency of depth points reprojected between frames, is ~530 px (nerf_map README).
      color_intrinsics: [530, 530, 320, 240, 640, 480]
      # The field cube (6 m, around the first keyframes' points) reaches far past the room's walls,
      # floor and ceiling; cells outside the box of all points so far (+0.3 m) stay empty, so rays
      # stop sampling there (100 s runs: 248 -> 134 samples per ray, Depth L1 0.58 -> 0.36 m).
      clip_to_content: true
      # Steps grow with distance from 1.3 m on (1 cm below): a further 134 -> 116 samples per ray.
      cone_angle: 0.0078125
      # Photometric pose refinement with a prior towards the given (ground-truth) poses: the
      # colour-only field fits its views better at slightly moved poses (0.6 cm / 0.5 deg without
      # the prior), which the evaluator's ground-truth renders cannot follow; the prior (30 per m^2
      # and rad^2) keeps the corrections at ~0.2 cm / 0.2 deg. 300 s, every 5th pose, back to back:
      # Depth L1 0.350 -> 0.198 m, PSNR 22.74 -> 22.97 dB (nerf_map README).
      pose_refinement: true
      pose_refinement_rotation_lr: 0.0003
      pose_refinement_translation_lr: 0.0003
      pose_refinement_start_step: 100
      pose_refinement_prior_translation: 30
      pose_refinement_prior_rotation: 30
      # Near-camera gradient scaling (Philip & Deschaintre 2023): training samples closer than
      # 0.5 m to their keyframe's camera get min(1, (t / 0.5 m)^2) of their gradient. Without it
      # 37-46 % of the weight in front of the surfaces sat within 0.25 m of the rendering camera.
      # 300 s, every 5th pose, two runs each alternating: PSNR 22.88 / 22.71 -> 23.59 / 23.35 dB,
      # Depth L1 0.222 / 0.227 -> 0.175 / 0.215 m; 2000 sequential steps 22.28 -> 22.70 dB,
      # 0.163 -> 0.163 m, 4000 steps 22.79 -> 23.26 dB, 0.187 -> 0.170 m (nerf_map README).
      near_gradient_scale_m: 0.5
      # Per-keyframe exposure / white balance (Kinect v1 auto exposure: gains 0.89-1.11 learned
      # here), the field at the keyframes' mean exposure, and renders at a frame's time with the
      # correction interpolated between the keyframes around it (SDK 1.4 render_at_time; nerf_map
      # README). 300 s, every 5th pose, three runs against the two above: PSNR 23.80 / 23.48 /
      # 23.69 dB (mean 23.66, was 23.47), Depth L1 0.164 / 0.173 / 0.143 m (mean 0.160, was 0.195):
      # the correction takes away part of the haze that explained exposure changes.
      keyframe_exposure: true
      keyframe_exposure_mean_gauge: true
pipeline:
  mode: realtime
  pace: max
  keyframe_queue: 128
  map_step_ms: 200
  train_after_s: 300
evaluation:
  render_stride: 1
  render_scale: 0.5
output:
  dir: runs/nerf_7scenes_replay
