# Payload (paper Fig. 7): 0.5 kg hung from the tip of the 5-module robot while controlling toward
# targets captured without it; `nominal` is the reference.
defaults:
  - /controller@variants.ours: ours
  - /controller@variants.ours_backtrack: ours_backtrack
  - /controller@variants.ours_2view: ours_2view   # does the side view read the sag the front view hardly shows?
  - /controller@variants.paper: paper
  - _base
  - _self_

name: payload
title: Payload 0.5 kg, 5 modules
module_counts: [5]
conditions:
  payload:
    physics: {payload_kg: 0.5}
    instructions: Hang the 0.5 kg mass from the tip plate.
