# What every experiment shares (not an experiment itself: the leading underscore). Each conf/exp/<name>.yaml
# lists it after its controller variants and states only what differs.
name: ???
title: ???
module_counts: [1, 2, 3, 4, 5]
postures: [twisted, forward, rightward, leftward, backward]
trials: 1
conditions:                # name -> changes to the sim's scene/physics while controlling (targets are
  nominal: {}              # always captured in the nominal scene)
random_targets:            # seeded random poses per module count, beside the named postures: an interval needs targets
  per_n: 0                 # 0: the named postures only
  seed: 2                  # no capture draws from it (poses 0, held-out 1), so no target was trained on
  coherence: [0.0, 1.0]    # the share of one pattern common to all modules, drawn as the captures draw theirs
mask_drop: null            # {channel: left|center|right}: remove that channel of every current mask
