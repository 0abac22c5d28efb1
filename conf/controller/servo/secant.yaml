# The secant servo a learned variant can close its loop with (src/control/servo.py).
after_steps: 3           # steps of the network alone, the pairs the first fit is made from
gain: 0.5                # λ: the share of the feature error removed per step
visible_px_per_v: 2.0    # a direction moving the features less than this per volt is left to the network
max_step_v: 1.5          # per muscle and step, as the baseline's
forget: 0.5              # weight of a step pair per step of age in the fit
excite_v: 0.5            # the nudge of one muscle per module during the network's steps
