# Augmentation ablation (paper Fig. 5c): final error with and without the rotation/translation
# augmentation of the single-module training masks, N = 1..5.
defaults:
  - /controller@variants.paper: paper
  - /controller@variants.paper_noaug: paper_noaug
  - _self_

name: ablation
title: Augmentation ablation
module_counts: [1, 2, 3, 4, 5]
postures: [twisted, forward, rightward, leftward, backward]
trials: 1
conditions:
  nominal: {}
mask_drop: null
