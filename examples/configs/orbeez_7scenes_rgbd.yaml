# Orbeez-SLAM as the paper runs it, RGB-D: the ORB front end tracks 7-Scenes redkitchen (500
# frames, fed at the sensor's 30 fps) while a hash-grid NeRF (CPU backend) trains online on its
# keyframes and an OpenVDB TSDF integrates their depth; BA corrections move both maps. A keyframe
# due while a map's queue is full is withheld (the paper's second keyframe condition) and
# counted in keyframes_dropped. After tracking the NeRF trains 120 s more (Fig. 6, "after the
# real-time SLAM is ended"); PSNR is recorded along the way (progress_at_s) and renders along
# all ground-truth poses at 320x240 give PSNR / Depth L1 per map.
dataset:
  format: 7scenes
  path: ../../../shared/data/7scenes_redkitchen_a
  sensor: rgbd
frontend:
  plugin: orb_frontend
  # ORB-SLAM2's RGB-D tracking, as the paper. orb_frontend's dense depth terms (point-to-plane ICP
  # between keyframes in BA; README "Dense depth terms in local BA") make both maps agree with the
  # depth: --set frontend.params.depth_alignment_neighbors=8 --set frontend.params.depth_alignment_weight=10,
  # back to back at load 1 (render_stride 10): TSDF at our own poses 6.8 -> 3.0 cm, along the
  # ground truth 15.7 -> 8.1 cm; NeRF Depth L1 at our poses 0.35 -> 0.18 m, PSNR along the ground
  # truth 15.0 -> 17.2 dB but at our poses 24.1 -> 23.5 dB; ATE 3.6 -> 4.2 cm. Not the paper's
  # tracker and a worse ATE, so off here.
  params: {sensor: rgbd, features: 1000}
maps:
  - plugin: nerf_map
    name: nerf
    compute: {plugin: gpu_cpu}
    # Colour loss only, as the paper. 7-Scenes' colour and depth cameras are not registered and the dataset camera
    # (f 585 px) is the depth sensor's; the NeRF trains and renders colour with the colour
    # camera's ~530 px (nerf_map README, as nerf_7scenes_replay.yaml).
    params:
      depth_weight: 0
      # As nerf_7scenes_replay.yaml (measured there): a 2^17-row table (3.4 M parameters, was
      # 2^19 / 12.2 M) and 32 Ki samples a step gave 2.5x the training steps on the CPU.
      log2_table_size: 17
      samples_per_step: 32768
      color_intrinsics: [530, 530, 320, 240, 640, 480]
      # As nerf_7scenes_replay.yaml (measured there, 100 s at stride 25): the occupancy grid ignores
      # cells outside the sparse points' box + 0.3 (map units), and steps grow with distance:
      # 248 -> 116 samples per ray, Depth L1 0.58 -> 0.34 m, renders 19 -> 12 s per 320x240 frame.
      clip_to_content: true
      # The box is fixed at the first training step, on the first keyframes' points: with the
      # default margin (0.1) a 3.5 m cube, and the later views reach past it. Realtime RGB-D, back to
      # back (nerf_map README): margin 0.5 (5.8 m cube) PSNR at our own poses 20.77 -> 21.79 dB,
      # Depth L1 0.51 -> 0.36 m, as nerf_7scenes_replay.yaml.
      bounds_margin: 0.5
      cone_angle: 0.0078125
      # Near-camera gradient scaling (as nerf_7scenes_replay.yaml; nerf_map README): training samples
      # nearer than 0.5 m to their keyframe's camera get min(1, (t / 0.5 m)^2) of their gradient, so
      # the floaters only one view sees stop growing. Realtime RGB-D, back to back, load 1-2, render
      # at our own poses every 10th frame: PSNR 22.38 -> 23.71 dB, Depth L1 0.48 -> 0.39 m (2784 /
      # 3017 steps); along the ground truth 14.93 -> 14.77 dB (the poses' limit, unchanged). The
      # monocular config sets t0 in map units (orbeez_7scenes_mono.yaml).
      near_gradient_scale_m: 0.5
      # Per-keyframe exposure / white balance (Kinect v1 auto exposure), the field at the keyframes'
      # mean exposure, renders at each evaluated frame's time with the correction interpolated
      # between the keyframes around it (SDK 1.4 render_at_time; as nerf_7scenes_replay.yaml).
      # Realtime, render at our own poses every 10th frame, one run each, load 1: PSNR 23.71 ->
      # 24.03 dB, Depth L1 0.392 -> 0.341 m (3017 / 3078 steps); along the ground truth 14.77 ->
      # 14.93 dB; ATE 3.60 / 3.52 cm. The monocular config has it too (measured there).
      keyframe_exposure: true
      keyframe_exposure_mean_gauge: true
  - plugin: tsdf_map
    name: tsdf
    params: {voxel_size: 0.02, truncation: 0.08}
pipeline:
  mode: realtime
  pace: dataset
  keyframe_queue: 32        # a CPU NeRF step must not make tracking withhold keyframes
  on_full: drop
  train_after_s: 120
evaluation:
  render_stride: 1
  render_scale: 0.5
  progress_at_s: [10, 30, 60, 120]
output:
  dir: runs/orbeez_7scenes_rgbd
