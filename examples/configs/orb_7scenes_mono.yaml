# ORB front end, monocular, on 7-Scenes redkitchen (colour only): two-view initialization, then
# tracking and local mapping; ATE after a Sim3 alignment (monocular scale is arbitrary).
dataset:
  format: 7scenes
  path: ../../../shared/data/7scenes_redkitchen_a
  sensor: monocular
frontend:
  plugin: orb_frontend
  params: {sensor: monocular, features: 1000}
pipeline:
  mode: sequential
output:
  dir: runs/orb_7scenes_mono
