# Mask loss (paper Fig. 8): one channel of every current mask removed before the controller sees it,
# with and without the reconstructor filling it back in. The target masks stay whole.
defaults:
  - /controller@variants.without_reconstruction: paper
  - /controller@variants.with_reconstruction: paper
  - /controller@variants.ours_without_reconstruction: ours
  - /controller@variants.ours_with_reconstruction: ours
  - /controller@variants.ours_backtrack_with_reconstruction: ours_backtrack
  - _base
  - _self_

name: mask_loss
title: Mask loss (left channel removed)
module_counts: [1, 3, 5]
mask_drop: {channel: left}
variants:
  without_reconstruction: {reconstruct: false}
  with_reconstruction: {reconstruct: true}
  ours_without_reconstruction: {reconstruct: false}
  ours_with_reconstruction: {reconstruct: true}
  ours_backtrack_with_reconstruction: {reconstruct: true}
