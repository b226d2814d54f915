# ORB front end, monocular, on the EuRoC V1_01 head (40 frames, drone still on the ground): the
# camera does not move, so the two-view initialization must refuse and every frame stays
# "initializing" (frames_initializing = frames in metrics.json; no ATE).
dataset:
  format: euroc
  path: ../../../shared/data/euroc_v101_head
  sensor: monocular
frontend:
  plugin: orb_frontend
  params: {sensor: monocular, features: 1000}
pipeline:
  mode: sequential
output:
  dir: runs/orb_euroc_mono
