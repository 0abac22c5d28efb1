# The smoke profile: the sections of params.yaml whose sizes it shrinks (same keys, same code paths).
# `make smoke` (python -m src.smoke) merges it over params.yaml into a scratch workspace and runs `dvc repro`
# there; a key params.yaml does not have is refused, so a typo cannot silently do nothing.
capture:
  grid_step_v: 2.5       # 3^3 = 27
  poses_per_n: 2
  bent_per_n: 1
  heldout_per_n: 1
  hard_per_n: 1
module_segmenter: &smoke_segmenter
  iterations: 4
  warmup: 1
  checkpoint_every: 2
module_segmenter_side: *smoke_segmenter
actuator_patches:
  multi_module: 6
  single_module: 2
actuator_patches_heldout:
  multi_module: 4
  single_module: 1
actuator_segmenter:
  iterations: 4
  warmup: 1
  checkpoint_every: 2
mask_dataset:
  source: oracle         # a 4-iteration segmenter finds nothing; the learned chain is still evaluated
augment:
  factor: 3
augment_none:
  factor: 1
mask_dataset_ours:
  source: oracle
augment_ours:
  factor: 3
side_channel:
  source: oracle
augment_2view:
  factor: 3
augment_ours_none:
  factor: 1
augment_2view_none:
  factor: 1
controller_paper: &smoke_controller
  iterations: 6
  batch_size: 16
  warmup: 2
  eval_every: 3
controller_paper_noaug: *smoke_controller
controller_ours: *smoke_controller
controller_ours_2view: *smoke_controller
reconstructor: &smoke_reconstructor
  iterations: 4
  batch_size: 8
  eval_every: 2
reconstructor_ours: *smoke_reconstructor
learning_metrics:
  pairs: 64
context_gap:
  pairs: 2
  perception: oracle
evaluate:
  perception: oracle     # a 4-iteration segmenter finds no modules; the control code paths still run
  overrides: ["steps=2", "exp.module_counts=[2]", "exp.postures=[twisted,rightward]",
              "exp.random_targets.per_n=1"]
