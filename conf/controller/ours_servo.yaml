# Ours with a closed loop on what each step did (src/control/servo.py): the first steps are ours', each with
# one muscle per module nudged so every direction is seen; then each module fits its own sensitivity of the mask
# features to its voltages and corrects ours' step where the image shows the error, keeping ours' step where it
# does not (a bend in depth seen from the front).
defaults:
  - ours
  - servo: secant
  - _self_
