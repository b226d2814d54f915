# ORB front end, monocular, on the 51-frame KITTI odometry snippet (1226x370 grey, 10 Hz), with
# ORB-SLAM2's KITTI setting of 2000 features; ATE after a Sim3 alignment.
dataset:
  format: kitti
  path: ../../../shared/data/kitti_odom_snippet_a
  sensor: monocular
frontend:
  plugin: orb_frontend
  params: {sensor: monocular, features: 2000}
pipeline:
  mode: sequential
output:
  dir: runs/orb_kitti_mono
