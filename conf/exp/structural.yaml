# Structural reconfiguration (paper Fig. 5a-b): the controller trained on one module drives robots
# of 1..5 modules toward five target postures each.
defaults:
  - /controller@variants.ours: ours
  - /controller@variants.ours_2view: ours_2view
  - /controller@variants.paper: paper
  - _self_

name: structural
title: Structural reconfiguration
module_counts: [1, 2, 3, 4, 5]
postures: [twisted, forward, rightward, leftward, backward]
trials: 1
conditions:                # name -> changes to the sim's scene/physics while controlling (targets are
  nominal: {}              # always captured in the nominal scene)
mask_drop: null            # {channel: left|center|right}: remove that channel of every current mask
