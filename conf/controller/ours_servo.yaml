# Ours with a closed loop on what each step did (src/control/servo.py): the first steps are ours', each with
# one muscle per module nudged so every direction is seen; then each module fits its own sensitivity of the mask
# features to its voltages and corrects ours' step where the image shows the error, keeping ours' step where it
# does not (a bend in depth seen from the front).
defaults:
  - ours
  - _self_

servo:
  after_steps: 3           # steps of ours alone, the pairs the first fit is made from
  gain: 0.5                # λ: the share of the feature error removed per step
  visible_px_per_v: 2.0    # a direction moving the features less than this per volt is left to the network
  max_step_v: 1.5          # per muscle and step, as the baseline's
  forget: 0.5              # weight of a step pair per step of age in the fit
  excite_v: 0.5            # the nudge during the first steps
