# Orbeez-SLAM, monocular: ORB two-view initialization and tracking on 7-Scenes redkitchen's
# colour images only (500 frames at 30 fps); the NeRF trains online on the keyframes (the
# sparse map fixes its scene box). Monocular scale is arbitrary: ATE after a Sim3 alignment, and
# the map is rendered in its own frame through it. No TSDF here: fed by the NeRF's rendered depth
# (tsdf_map depth_from_map: nerf) each keyframe waits on a 10-20 s CPU render, the map queue
# fills and the tracker, denied keyframes, lost 30% of the frames (measured at b1b6f17; add it
# back on a GPU backend).
dataset:
  format: 7scenes
  path: ../../../shared/data/7scenes_redkitchen_a
  sensor: monocular
frontend:
  plugin: orb_frontend
  params: {sensor: monocular, features: 1000}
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
      # Depth L1 0.51 -> 0.36 m, as nerf_7scenes_replay.yaml. Monocular: not measured; the margin is a
      # fraction of the box, so it carries over to the monocular scale.
      bounds_margin: 0.5
      cone_angle: 0.0078125
      # As orbeez_7scenes_rgbd.yaml: near-camera gradient scaling and per-keyframe exposure (mean
      # gauge) rendered at each frame's time. The map's unit is the monocular scale, ~2.2 m here
      # (ate_scale 2.19), so t0 = 0.23 map units is the RGB-D configs' 0.5 m. Realtime, render at our
      # own poses every 10th frame, both together against neither, one run each, load 1: PSNR
      # 23.34 -> 24.10 dB (3168 / 3139 steps); along the ground truth 15.63 -> 15.69 dB (the poses'
      # limit); ATE 3.30 / 3.28 cm Sim3, 102 keyframes each.
      near_gradient_scale_m: 0.23
      keyframe_exposure: true
      keyframe_exposure_mean_gauge: true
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
  dir: runs/orbeez_7scenes_mono
