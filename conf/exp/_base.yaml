# What every experiment shares (not an experiment itself: the leading underscore). Each conf/exp/<name>.yaml
# lists it after its controller variants and states only what differs.
name: ???
title: ???
module_counts: [1, 2, 3, 4, 5]
postures: [twisted, forward, rightward, leftward, backward]
trials: 1
conditions:                # name -> changes to the sim's scene/physics while controlling (targets are
  nominal: {}              # always captured in the nominal scene)
mask_drop: null            # {channel: left|center|right}: remove that channel of every current mask
