# Ours with two views, judging each step as `ours_backtrack` does: by both outlines, so a step that moved the robot
# away from its target in depth (which the side view shows and the front view hides) is taken back too.
defaults:
  - ours_2view
  - backtrack: outline
  - _self_
