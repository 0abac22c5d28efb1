# What `dvc repro` tracks. Each stage reads its own section. `profile: smoke` merges the
# `smoke:` sections over these (same code paths, tiny sizes): `make smoke` runs that profile in
# a scratch workspace, `dvc exp run -S profile=smoke` runs it here.
profile: default

capture:
  rig: sim                 # a config under conf/rig/ (hardware: the real robot)
  rig_overrides: []        # Hydra overrides of that config, e.g. ["scene.noise_std=0"]
  grid_step_v: 0.5         # {0, 0.5, ..., 5}^3 = 1331 single-module samples
  poses_per_n: 50
  module_counts: [1, 2, 3, 4, 5]
  seed: 0
  heldout_per_n: 20        # fresh poses with their own seed, for evaluation only
  heldout_seed: 1

coco_modules:              # LabelMe -> COCO for the module segmenter
  labels: [module]
  ignore: [left, center, right]   # muscle polygons in the same files, used by the actuator set
  val_fraction: 0.2
  seed: 0

smoke:
  capture:
    grid_step_v: 2.5       # 3^3 = 27
    poses_per_n: 2
    heldout_per_n: 1
