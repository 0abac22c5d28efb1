# What `dvc repro` tracks. Each stage reads its own section. The smoke profile (params.smoke.yaml: the same
# sections, tiny sizes) is merged over this file into a scratch workspace by `make smoke`.
profile: default           # the profile's name, recorded with what the stages train; the smoke workspace says smoke

capture:
  rig: sim                 # a config under conf/rig/ (hardware: the real robot)
  rig_overrides: []        # Hydra overrides of that config, e.g. ["scene.noise_std=0"]
  grid_step_v: 0.5         # {0, 0.5, ..., 5}^3 = 1331 single-module samples
  poses_per_n: 50          # random poses per N the module segmenters train on, and
  bent_per_n: 30           # chains bent one way at 50-100 % of V_max, so far-turned tips are trained on too
  bent_seed: 4
  module_counts: [1, 2, 3, 4, 5]
  pose_coherence: [0.0, 1.0]   # share of one pattern common to all modules: 0 independent, 1 all bend alike
  seed: 0
  heldout_per_n: 20        # fresh poses with their own seed, for evaluation only
  heldout_seed: 1
  hard_per_n: 20           # held-out hard chains: the whole robot bent hard one way, mostly in depth (evaluation only)
  hard_seed: 3

capture_tilted:            # the grid again, each sample on a mount tilted in depth (ours); plans from `capture`
  pitch_deg: [-30, -20, -10, 10, 20, 30]   # chain bases over the pose plan: depth tilt p99 19°, max 26°
  side_view: true          # the same samples through the side camera too (ours_2view's 4th channel)
  seed: 0

capture_context:           # the grid again, the driven module among passive (0 V) neighbours (ours); plans from `capture`
  positions: [1, 2, 3, 4, 5]   # chain position of the driven module, each equally often (1: the top)
  max_modules: 5           # the chain: min(position + 1, max_modules) modules, a passive neighbour below
  pitch_deg: [-30, -15, 0, 15, 30]   # mount pitch per sample, as capture_tilted (bends above tilt a base)
  side_view: true          # the same samples through the side camera too (ours_2view)
  seed: 0

capture_side:              # the grid and poses again through the side camera (ours_2view); plans from `capture`
  rig_overrides: ["camera.side_view=true"]
  view: side
  sets: [grid, poses]

coco_modules: &coco_modules  # LabelMe -> COCO for the module segmenter
  labels: [module]
  ignore: [left, center, right]   # muscle polygons in the same files, used by the actuator set
  val_fraction: 0.2
  seed: 0

coco_side_modules:         # the side view's pose captures, for the side module segmenter
  <<: *coco_modules

coco_heldout_modules:      # the held-out poses, all for evaluation
  labels: [module]
  ignore: [left, center, right]
  val_fraction: 1.0
  seed: 0

coco_actuators:            # LabelMe patches -> COCO for the actuator segmenter
  labels: [left, center, right]
  ignore: []
  val_fraction: 0.2
  seed: 0

coco_heldout_actuators:
  labels: [left, center, right]
  ignore: []
  val_fraction: 1.0
  seed: 0

module_segmenter: &module_segmenter
  arch: resnet18_fpn_slim  # or resnet50_fpn (COCO weights from coco_weights / the torch cache if present)
  coco_weights: null
  classes: [module]
  min_size: 288            # input short side; 480x640 images run at 288x384
  max_size: 384
  anchor_sizes: [16, 32, 64, 128, 256]
  anchor_ratios: [0.5, 1.0, 2.0]   # height / width
  max_detections: 10
  score_thresh: 0.5        # detections kept by the module extractor
  iterations: 1000         # shorter schedules end with the loss still falling (docs/decisions.md)
  warmup: 30
  batch_size: 2
  lr: 0.001
  checkpoint_every: 50
  inference_precision: bf16  # at run time the backbone under bf16 autocast where the hardware has it, the heads fp32
  seed: 0                    # (training stays fp32: docs/decisions.md)

module_segmenter_side:     # the same segmenter for the side camera (ours_2view), on its pose captures
  <<: *module_segmenter

actuator_patches:          # patches cut by the module extractor, labelled from ground truth on the sim
  multi_module: 50         # from N >= 2 pose images
  single_module: 50        # from N = 1 pose images
  seed: 0

actuator_patches_heldout:
  multi_module: 60
  single_module: 20
  seed: 1

actuator_segmenter:
  arch: resnet18_fpn_slim
  coco_weights: null
  classes: [left, center, right]
  flip_swap: {left: right, right: left}   # a mirrored patch swaps the outer muscles
  min_size: 160
  max_size: 160
  anchor_sizes: [8, 16, 32, 64, 128]
  anchor_ratios: [2.0, 4.0, 8.0]   # muscles are tall
  max_detections: 10
  actuator_masks: {score_thresh: 0.5, min_area_px: 20}
  iterations: 1000         # shorter schedules end with the loss still falling
  warmup: 30
  batch_size: 4
  lr: 0.001
  checkpoint_every: 50
  inference_precision: bf16
  seed: 0

mask_dataset:              # grid images -> (L/C/R mask, voltage) pairs
  source: learned          # learned: the trained perception chain; oracle: sim ground truth

augment:                   # each pair x factor (copy 0 is the original), random rotation + translation
  factor: 20
  rotation_deg: auto       # auto: from the module tilt measured in chain patches (reports/learning/augment.json)
  translate_frac: auto     # fraction of the patch side; auto as above
  scale: null              # e.g. [0.9, 1.1] emulates depth motion; off, as in the paper
  seed: 0

augment_none: &augment_none  # the ablation's data set: the same stage, factor 1
  factor: 1
  rotation_deg: 0
  translate_frac: 0
  scale: null
  seed: 0

mask_dataset_ours:         # the same pairs in canonical module frames (src/perception/frames.py), level + tilted grid
  source: learned
  frame:
    kind: canonical
    window_frac: 0.18      # fixed scale: window side = 0.18 x image height (a rest module spans ~0.7 of it)
    base_y: 0.12           # the base point sits 12 % of the side below the patch top
    band_frac: 0.05        # the base line is fitted to this band of the module's mask (of the window)
    keep_dilate_frac: 0.03 # neighbours suppressed outside the module's own instance mask grown by this

augment_ours: &augment_ours  # canonical frames: rotation = base-line error, scale = depth size spread
  factor: 20
  rotation_deg: auto
  translate_frac: auto
  scale: auto
  seed: 0

side_channel:              # the side view's module silhouette as a 4th mask channel (ours_2view)
  source: learned          # learned: the side module segmenter; oracle: the side view's label map

augment_2view:             # as augment_ours; one transform for all four channels
  <<: *augment_ours

augment_ours_none:         # the set the ours controller trains on: the level grid's pairs as captured
  <<: *augment_none        # (factor 1); augmentation makes chains worse for ours, as for paper, and so do
  captures: [level]        # the tilted-base and passive-neighbour grids (docs/decisions.md)

augment_2view_none:        # the same for ours_2view
  <<: *augment_none

controller_paper: &controller_paper   # the paper's voltage predictor, trained on the augmented set
  kind: controller
  variant: paper
  arch: {channels: [32, 64, 128], kernel: 5, hidden: 128, dropout: 0.1, input_size: 32}
  pairs: random            # anchor and partner drawn independently (the paper)
  predicts: absolute       # the partner's voltage
  gain: 0.5                # K of the control update v <- v + K (v_hat - v)
  iterations: 5000
  batch_size: 128
  lr: 0.001
  warmup: 50
  weight_decay: 0.0
  smooth_l1_beta: 0.1      # in units of V_max (0.5 V)
  precision: bf16          # bf16 autocast where the hardware has it (else fp32; src/core/training.py)
  eval_every: 100
  val_fraction: 0.1        # of the grid samples, with all their augmented copies
  split_seed: 0
  seed: 0

controller_paper_noaug:    # the ablation: same network and budget, no augmentation
  <<: *controller_paper
  variant: paper_noaug

controller_ours: &controller_ours  # same network; canonical frames, near pairs, delta prediction
  <<: *controller_paper
  variant: ours
  iterations: 5000         # the paper's; with the null step and turned targets the longer fit costs the chains
                           # nothing (docs/decisions.md)
  pairs: near+random
  near_fraction: 0.5       # half the pairs: partner within near_radius_v of the anchor on every muscle
  near_radius_v: 1.0
  predicts: delta          # partner - anchor
  gain: 0.7                # the delta is where to go from here, but with turned targets (conf/controller/ours.yaml)
                           # K = 1 overshoots down the chain (repeatability std 0.09 against 0.03; docs/decisions.md)

controller_ours_2view:     # ours with the side view's silhouettes (11 input channels)
  <<: *controller_ours
  variant: ours_2view
  iterations: 1200         # 5000 measured no better in closed loop (docs/decisions.md)
  gain: 1.0                # its targets are not turned: the full step (checked stable in the sim)

reconstructor: &reconstructor  # three light U-Nets, one per missing channel, on the augmented set
  kind: reconstructor
  arch: {base: 8}          # 8-16-32 channels
  iterations: 1200
  batch_size: 16
  lr: 0.001
  precision: bf16          # as the controllers (src/core/training.py)
  eval_every: 100
  val_fraction: 0.1
  split_seed: 0
  seed: 0

context_gap:               # chain module vs single module at equal voltages, per controller (sim, learned)
  variants: [paper, ours]
  pairs: 40
  chain_modules: 3
  position: 2              # the middle module: neighbours above and below
  perception: null         # null: learned; oracle: ground truth
  seed: 0

reconstructor_ours:        # the same, on the augmented canonical-frame set (ours, ours_2view)
  <<: *reconstructor

learning_metrics:
  pairs: 2000              # held-out pairs per measurement
  seed: 0

evaluate:                  # every experiment on the simulated rig (step budget: conf/config.yaml `steps`)
  rig: sim
  experiments: [structural, repeatability, ablation, perturbation, payload, mask_loss, baseline]
  perception: null         # null: each controller variant's own (learned); oracle: the sim's ground truth
  overrides: []            # Hydra overrides applied to every experiment, e.g. ["steps=12"]
