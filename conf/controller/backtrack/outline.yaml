# The step judge a learned variant can take (src/control/backtrack.py): the robot's outline in the front view
# against the target's.
warmup_steps: 2          # the first two steps are the network's, unjudged (the first one may bend the wrong way)
tolerance: 0.02          # worse: more than 2 % above the best state's discrepancy (1 − IoU of the outlines)
shrink: 0.5              # each taken-back step half as long as the one before
end_at_best_below: 0.5   # the last command returns to the volts of the best image seen since the first step, when
                         # that image's discrepancy is below 0.5 (its outline shares over half the target's union)
