# Primary config: pick a rig (and, for experiments, an experiment) from the menus under conf/.
defaults:
  - rig: sim
  - _self_
