# The paper's camera: a 1920×1080 webcam (C920) 3.3 m from the robot.
defaults:
  - sim
  - _self_

camera:
  width: 1920
  height: 1080
  distance_m: 3.3
  fovy_deg: 43.3
