# Trial-to-trial repeatability (paper: 5 modules, twisted, 5 trials, final normalized MSE 0.33 ± 0.01).
# Trials share the target image and differ in the sensor-noise stream.
defaults:
  - /controller@variants.ours: ours
  - /controller@variants.ours_backtrack: ours_backtrack
  - /controller@variants.paper: paper
  - _base
  - _self_

name: repeatability
title: Repeatability, 5 modules, twisted
module_counts: [5]
postures: [twisted]
trials: 5
