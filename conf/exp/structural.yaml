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
random_targets:
  per_n: 19               # with the five named postures, 24 targets per N: ours' N = 5 interval within ±0.05
