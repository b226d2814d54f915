# ORB front end, RGB-D, on 7-Scenes redkitchen (first 500 frames, fx = fy = 585): tracking and
# local mapping only (no map plugin), scored by ATE (SE3) against the KinectFusion poses.
dataset:
  format: 7scenes
  path: ../../../shared/data/7scenes_redkitchen_a
  sensor: rgbd
frontend:
  plugin: orb_frontend
  params: {sensor: rgbd, features: 1000}
pipeline:
  mode: sequential
output:
  dir: runs/orb_7scenes_rgbd
