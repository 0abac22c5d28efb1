# Ours judging each step by the image it produced (src/control/backtrack.py): after the first steps, a step that
# moved the robot's outline away from the target's is taken back, and the next one starts from the best state seen,
# half as far along the step that left it. No extra capture, no model.
defaults:
  - ours
  - _self_

backtrack:
  warmup_steps: 2          # the first two steps are the network's, unjudged (the first one may bend the wrong way)
  tolerance: 0.02          # worse: more than 2 % above the best state's discrepancy (1 − IoU of the outlines)
  shrink: 0.5              # each taken-back step half as long as the one before
