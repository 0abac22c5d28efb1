# Primary config: pick a rig, an experiment and its controller variants from the menus under conf/.
#   python -m src.run_experiment exp=payload [rig=hardware] [steps=12] [out_dir=PATH]
# Experiments (conf/exp/) list their controller variants (conf/controller/); docs/experiments.md.
defaults:
  - rig: sim
  - exp: structural
  - perception_chain       # the learned perception chain's settings, shared with the pipeline's stages
  - override hydra/job_logging: stdout   # log to the terminal; no files of Hydra's own
  - _self_

steps: 8                   # control steps per run: twice the paper's convergence (about 4 at K = 0.5)
frames_per_capture: 16     # each capture of an experiment is the mean of 16 camera frames (≈0.5 s at 30 fps):
                           # the robot is at rest, so only the sensor noise falls (std /4); data capture takes 1
initial_volts: 0.0         # every run starts from the vented robot (this voltage on every muscle)
max_skipped_steps: 3       # consecutive steps skipped on a module-count mismatch before a run ends
seed: 0                    # sensor-noise streams of the sim derive from it (per target and per run)
perception: null           # learned | oracle: overrides every variant's perception (oracle: sim only)
only_variants: null        # e.g. [ours, paper]: run only these of the experiment's variants (null: all)
models_dir: models         # checkpoints: module_segmenter.pt, actuator_segmenter.pt, reconstructor.pt,
                           # and each variant's `checkpoint`
out_dir: null              # a run's reports; null: reports/experiments/<exp.name>/
tracking: true             # also log to MLflow (reports/ are written first either way)

target:                    # your own target instead of the experiment's postures
  image: null              # PATH to a whole-body image (any N; the module count comes from the image)
  labels: null             # its ground-truth label map (a sim capture's labels/ PNG), for perception=oracle
  voltages: null           # sim only: [[v_L, v_C, v_R], ...], one triple per module from the base

# Target postures: hidden voltage patterns (never shown to a controller), one [L, C, R] per module,
# repeated down the robot. Left/right muscles face the camera, the center one is behind it, so
# forward/backward bend in depth and rightward/leftward in the image plane.
postures:
  twisted: [[4.0, 0.0, 1.0], [0.0, 1.0, 4.0]]
  forward: [[3.5, 0.0, 3.5]]
  rightward: [[0.0, 2.0, 4.0]]
  leftward: [[4.0, 2.0, 0.0]]
  backward: [[0.0, 4.0, 0.0]]

hydra:
  output_subdir: null      # reports go to out_dir, not to Hydra's outputs/
  run:
    dir: .
