# Structural reconfiguration (paper Fig. 5a-b): the controller trained on one module drives robots
# of 1..5 modules toward five target postures each.
defaults:
  - /controller@variants.ours: ours
  - /controller@variants.ours_2view: ours_2view
  - /controller@variants.ours_backtrack: ours_backtrack
  - /controller@variants.paper: paper
  - _base
  - _self_

name: structural
title: Structural reconfiguration
random_targets:           # with the five named postures 24 targets per N, 37 at N = 5 where runs spread most:
  per_n: {1: 19, 2: 19, 3: 19, 4: 19, 5: 32}   # a ±0.05 interval needs (1.96 std / 0.05)² targets
