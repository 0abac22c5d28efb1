# Ours judging each step by the image it produced (src/control/backtrack.py): after the first steps, a step that
# moved the robot's outline away from the target's is taken back, and the next one starts from the best state seen,
# half as far along the step that left it; the last command returns to the best image's volts. No extra capture,
# no model.
defaults:
  - ours
  - backtrack: outline
  - _self_
