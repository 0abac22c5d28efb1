# Each stage reads its own section of params.yaml; `make smoke` runs this file on the smoke profile (params.smoke.yaml).
stages:
  capture:
    # Captures the single-module voltage grid, random N = 1..5 poses and held-out poses on the rig in use.
    cmd: python -m src.stages.capture --out data/capture
    deps:
      - src/config.py
      - src/core/labels.py
      - src/core/workers.py
      - src/data/atomic.py
      - src/data/capture.py
      - src/data/labelme.py
      - src/rig
      - src/stages/capture.py
      - conf/rig
    params:
      - profile
      - capture
    outs:
      - data/capture:
          persist: true   # kept across a killed run so the rerun resumes

  capture_side:
    # Captures the same grid and poses through the side camera (same voltages and seeds), for ours_2view.
    cmd: python -m src.stages.capture_side --out data/capture_side
    deps:
      - src/config.py
      - src/core/labels.py
      - src/core/workers.py
      - src/data/atomic.py
      - src/data/capture.py
      - src/data/labelme.py
      - src/rig
      - src/stages/capture_side.py
      - conf/rig
    params:
      - profile
      - capture
      - capture_side
    outs:
      - data/capture_side:
          persist: true   # kept across a killed run so the rerun resumes

  capture_tilted:
    # Captures the grid again, each sample on a base tilted in depth (as chain modules see theirs), for ours.
    cmd: python -m src.stages.capture_tilted --out data/capture_tilted
    deps:
      - src/config.py
      - src/core/labels.py
      - src/core/workers.py
      - src/data/atomic.py
      - src/data/capture.py
      - src/data/coverage.py
      - src/data/labelme.py
      - src/rig
      - src/stages/capture_tilted.py
      - conf/rig
    params:
      - profile
      - capture
      - capture_tilted
    outs:
      - data/capture_tilted:
          persist: true   # kept across a killed run so the rerun resumes

  capture_context:
    # Captures the grid again on one module of a chain whose other modules stay passive (0 V), for ours.
    cmd: python -m src.stages.capture_context --out data/capture_context
    deps:
      - src/config.py
      - src/core/labels.py
      - src/core/workers.py
      - src/data/atomic.py
      - src/data/capture.py
      - src/data/coverage.py
      - src/data/labelme.py
      - src/rig
      - src/stages/capture_context.py
      - src/stages/capture_tilted.py
      - conf/rig
    params:
      - profile
      - capture
      - capture_context
    outs:
      - data/capture_context:
          persist: true   # kept across a killed run so the rerun resumes

  coco:
    # Converts LabelMe annotations into COCO train/val files for a segmenter.
    foreach:
      modules: {input: data/capture/poses}
      side_modules: {input: data/capture_side/poses}
      heldout_modules: {input: data/capture/heldout}
      actuators: {input: data/actuator_patches/patches}
      heldout_actuators: {input: data/actuator_patches_heldout/patches}
    do:
      cmd: python -m src.stages.labelme_to_coco --dataset coco_${key} --input ${item.input} --out data/coco/${key}
      deps:
        - src/config.py
        - src/data/atomic.py
        - src/data/coco.py
        - src/stages/labelme_to_coco.py
        - ${item.input}
      params:
        - coco_${key}
      outs:
        - data/coco/${key}

  module_segmenter:
    # Trains the module segmenter (Mask R-CNN, one class) on the pose images of every module count.
    cmd: >-
      python -m src.stages.train_segmenter --name module_segmenter --coco data/coco/modules
      --out models/module_segmenter.pt --report reports/segmenters
    deps:
      - src/config.py
      - src/tracking.py
      - src/core/training.py
      - src/data/atomic.py
      - src/perception/segmenter.py
      - src/perception/train.py
      - src/stages/train_segmenter.py
      - data/coco/modules
    params:
      - module_segmenter
    outs:
      - models/module_segmenter.pt
    metrics:
      - reports/segmenters/module_segmenter.json:
          cache: false
    plots:
      - reports/segmenters/module_segmenter_loss.csv:
          x: step
          y: loss
          cache: false

  module_segmenter_side:
    # Trains the same module segmenter on the side camera's pose images (ours_2view).
    cmd: >-
      python -m src.stages.train_segmenter --name module_segmenter_side --coco data/coco/side_modules
      --out models/module_segmenter_side.pt --report reports/segmenters
    deps:
      - src/config.py
      - src/tracking.py
      - src/core/training.py
      - src/data/atomic.py
      - src/perception/segmenter.py
      - src/perception/train.py
      - src/stages/train_segmenter.py
      - data/coco/side_modules
    params:
      - module_segmenter_side
    outs:
      - models/module_segmenter_side.pt
    metrics:
      - reports/segmenters/module_segmenter_side.json:
          cache: false
    plots:
      - reports/segmenters/module_segmenter_side_loss.csv:
          x: step
          y: loss
          cache: false

  actuator_patches:
    # Cuts module patches with the trained module extractor and labels their muscles from ground truth.
    foreach:
      actuator_patches: {poses: data/capture/poses, out: data/actuator_patches}
      actuator_patches_heldout: {poses: data/capture/heldout, out: data/actuator_patches_heldout}
    do:
      cmd: >-
        python -m src.stages.actuator_patches --section ${key} --module-segmenter models/module_segmenter.pt
        --poses ${item.poses} --out ${item.out}
      deps:
        - src/config.py
        - src/core
        - src/data/atomic.py
        - src/data/capture.py
        - src/data/labelme.py
        - src/perception
        - src/rig
        - src/stages/actuator_patches.py
        - models/module_segmenter.pt
        - ${item.poses}
      params:
        - conf/perception_chain.yaml:
            - perception_chain.patches
        - ${key}
      outs:
        - ${item.out}

  actuator_segmenter:
    # Trains the actuator segmenter (Mask R-CNN, left/center/right) on the extractor's patches.
    cmd: >-
      python -m src.stages.train_segmenter --name actuator_segmenter --patches --coco data/coco/actuators
      --out models/actuator_segmenter.pt --report reports/segmenters
    deps:
      - src/config.py
      - src/tracking.py
      - src/core/training.py
      - src/data/atomic.py
      - src/perception/segmenter.py
      - src/perception/train.py
      - src/stages/train_segmenter.py
      - data/coco/actuators
    params:
      - conf/perception_chain.yaml:
          - perception_chain.patches
      - actuator_segmenter
    outs:
      - models/actuator_segmenter.pt
    metrics:
      - reports/segmenters/actuator_segmenter.json:
          cache: false
    plots:
      - reports/segmenters/actuator_segmenter_loss.csv:
          x: step
          y: loss
          cache: false

  evaluate_perception:
    # Measures both segmenters and the whole perception chain on held-out captures and held-out hard chains.
    cmd: python -m src.stages.evaluate_perception --out reports/segmenters/metrics.json
    deps:
      - src/config.py
      - src/core
      - src/data/atomic.py
      - src/data/capture.py
      - src/data/labelme.py
      - src/experiments/plots.py
      - src/perception
      - src/rig
      - src/stages/evaluate_perception.py
      - models/module_segmenter.pt
      - models/actuator_segmenter.pt
      - data/coco/heldout_modules
      - data/coco/heldout_actuators
      - data/capture/heldout
      - data/capture/hard
    params:
      - conf/perception_chain.yaml:
          - perception_chain.module_score_thresh
          - perception_chain.module_fill_floor
          - perception_chain.module_chain_floor
    metrics:
      - reports/segmenters/metrics.json:
          cache: false
    plots:
      - reports/segmenters/hard_chains.png:   # the hard chains, detected modules outlined and numbered
          cache: false

  pose_coverage:
    # Measures how far the segmenters' training chains turn in depth and sideways, against the experiments' targets.
    cmd: python -m src.stages.pose_coverage --out reports/segmenters/coverage.json --figure reports/segmenters/coverage.png
    deps:
      - src/config.py
      - src/core/labels.py
      - src/core/workers.py
      - src/data/atomic.py
      - src/data/capture.py
      - src/data/coverage.py
      - src/data/labelme.py
      - src/experiments/config.py
      - src/experiments/metrics.py
      - src/experiments/plots.py
      - src/experiments/targets.py
      - src/perception/extractor.py
      - src/rig
      - src/stages/pose_coverage.py
      - conf/config.yaml
      - conf/rig
      - conf/exp
    params:
      - capture
      - evaluate.experiments
    metrics:
      - reports/segmenters/coverage.json:
          cache: false
    plots:
      - reports/segmenters/coverage.png:   # tip turn histograms per N: training poses, held-out sets, targets
          cache: false

  mask_dataset:
    # Turns every single-module grid image into a (left/center/right mask, voltage) pair with the learned perception.
    cmd: >-
      python -m src.stages.mask_dataset --grid data/capture/grid --models models
      --out data/learning/base.npz --report reports/learning/mask_dataset.json
    deps:
      - src/config.py
      - src/core
      - src/data/atomic.py
      - src/data/capture.py
      - src/data/labelme.py
      - src/learning/maskset.py
      - src/perception
      - src/rig
      - src/stages/mask_dataset.py
      - models/module_segmenter.pt
      - models/actuator_segmenter.pt
      - data/capture/grid
    params:
      - mask_dataset
      - conf/perception_chain.yaml:
          - perception_chain.patches
          - perception_chain.module_score_thresh
    outs:
      - data/learning/base.npz
    metrics:
      - reports/learning/mask_dataset.json:
          cache: false

  mask_dataset_ours:
    # The level, tilted-base and passive-neighbour grid pairs in canonical module frames (level base, fixed scale).
    cmd: >-
      python -m src.stages.mask_dataset --section mask_dataset_ours --grid data/capture/grid
      data/capture_tilted/grid data/capture_context/grid --models models --out data/learning/base_ours.npz
      --report reports/learning/mask_dataset_ours.json
    deps:
      - src/config.py
      - src/core
      - src/data/atomic.py
      - src/data/capture.py
      - src/data/labelme.py
      - src/learning/maskset.py
      - src/perception
      - src/rig
      - src/stages/mask_dataset.py
      - models/module_segmenter.pt
      - models/actuator_segmenter.pt
      - data/capture/grid
      - data/capture_tilted/grid
      - data/capture_context/grid
    params:
      - mask_dataset_ours
      - conf/perception_chain.yaml:
          - perception_chain.patches
          - perception_chain.module_score_thresh
    outs:
      - data/learning/base_ours.npz
    metrics:
      - reports/learning/mask_dataset_ours.json:
          cache: false

  side_channel:
    # Adds the side view's module silhouette, in the same canonical frame, as a 4th channel of every pair.
    cmd: >-
      python -m src.stages.side_channel --base data/learning/base_ours.npz --side data/capture_side/grid
      data/capture_tilted/side data/capture_context/side --models models --out data/learning/base_2view.npz
      --report reports/learning/side_channel.json
    deps:
      - src/config.py
      - src/core
      - src/data/atomic.py
      - src/data/capture.py
      - src/data/labelme.py
      - src/learning/maskset.py
      - src/perception
      - src/rig
      - src/stages/side_channel.py
      - models/module_segmenter_side.pt
      - data/learning/base_ours.npz
      - data/capture_side/grid
      - data/capture_tilted/side
      - data/capture_context/side
    params:
      - side_channel
      - conf/perception_chain.yaml:
          - perception_chain.module_score_thresh
    outs:
      - data/learning/base_2view.npz
    metrics:
      - reports/learning/side_channel.json:
          cache: false

  augment:
    # Copies every pair with random rotations and translations (ranges measured on the chain); factor 1 for the ablation.
    foreach:
      augment: {base: data/learning/base.npz, out: data/learning/augmented.npz}
      augment_none: {base: data/learning/base.npz, out: data/learning/noaug.npz}
    do:
      cmd: >-
        python -m src.stages.augment --section ${key} --base ${item.base} --poses data/capture/poses
        --out ${item.out} --report reports/learning/${key}.json
      deps:
        - src/config.py
        - src/core
        - src/data/atomic.py
        - src/data/capture.py
        - src/data/labelme.py
        - src/learning/augment.py
        - src/learning/maskset.py
        - src/perception
        - src/rig
        - src/stages/augment.py
        - ${item.base}
        - data/capture/poses
      params:
        - ${key}
      outs:
        - ${item.out}
      metrics:
        - reports/learning/${key}.json:
            cache: false

  augment_canonical:
    # The same stage for canonical-frame sets: ranges measured in that frame, base lines from the learned segmenter.
    # The *_none sets (factor 1) train the ours controllers; the augmented ones the reconstructor and the metrics.
    foreach:
      augment_ours: {base: data/learning/base_ours.npz, out: data/learning/augmented_ours.npz}
      augment_2view: {base: data/learning/base_2view.npz, out: data/learning/augmented_2view.npz}
      augment_ours_none: {base: data/learning/base_ours.npz, out: data/learning/noaug_ours.npz}
      augment_2view_none: {base: data/learning/base_2view.npz, out: data/learning/noaug_2view.npz}
    do:
      cmd: >-
        python -m src.stages.augment --section ${key} --base ${item.base} --poses data/capture/poses
        --module-segmenter models/module_segmenter.pt --out ${item.out} --report reports/learning/${key}.json
      deps:
        - src/config.py
        - src/core
        - src/data/atomic.py
        - src/data/capture.py
        - src/data/labelme.py
        - src/learning/augment.py
        - src/learning/maskset.py
        - src/perception
        - src/rig
        - src/stages/augment.py
        - models/module_segmenter.pt
        - ${item.base}
        - data/capture/poses
      params:
        - ${key}
        - conf/perception_chain.yaml:
            - perception_chain.module_score_thresh
      outs:
        - ${item.out}
      metrics:
        - reports/learning/${key}.json:
            cache: false

  train:
    # Trains the voltage predictors (paper with and without augmentation, ours without) and the mask reconstructors.
    foreach:
      controller_paper: {data: data/learning/augmented.npz, y: val_mae_volts}
      controller_paper_noaug: {data: data/learning/noaug.npz, y: val_mae_volts}
      controller_ours: {data: data/learning/noaug_ours.npz, y: val_mae_volts}
      controller_ours_2view: {data: data/learning/noaug_2view.npz, y: val_mae_volts}
      reconstructor: {data: data/learning/augmented.npz, y: val_iou_center}
      reconstructor_ours: {data: data/learning/augmented_ours.npz, y: val_iou_center}
    do:
      cmd: >-
        python -m src.stages.train_controller --section ${key} --data ${item.data}
        --out models/${key}.pt --report reports/learning
      deps:
        - src/config.py
        - src/tracking.py
        - src/core
        - src/data/atomic.py
        - src/learning/maskset.py
        - src/learning/models.py
        - src/learning/train.py
        - src/perception/segmenter.py
        - src/stages/train_controller.py
        - ${item.data}
      params:
        - ${key}
      outs:
        - models/${key}.pt
      metrics:
        - reports/learning/${key}.json:
            cache: false
      plots:
        - reports/learning/${key}_curve.csv:
            x: step
            y: ${item.y}
            cache: false

  learning_metrics:
    # Measures both controllers and the reconstructor on held-out grid samples, clean and augmented.
    cmd: python -m src.stages.learning_metrics --models models --data data/learning --out reports/learning/metrics.json
    deps:
      - src/config.py
      - src/core
      - src/data/atomic.py
      - src/learning
      - src/perception/segmenter.py
      - src/stages/learning_metrics.py
      - models/controller_paper.pt
      - models/controller_paper_noaug.pt
      - models/controller_ours.pt
      - models/controller_ours_2view.pt
      - models/reconstructor.pt
      - models/reconstructor_ours.pt
      - data/learning/augmented.npz
      - data/learning/noaug.npz
      - data/learning/base_ours.npz
      - data/learning/augmented_ours.npz
      - data/learning/base_2view.npz
      - data/learning/augmented_2view.npz
    params:
      - learning_metrics
    metrics:
      - reports/learning/metrics.json:
          cache: false

  context_gap:
    # Shows one module state as a single module and inside a chain: does each controller ask the same of both?
    cmd: python -m src.stages.context_gap --models models --out reports/learning/context_gap.json
    deps:
      - src/config.py
      - src/control
      - src/core
      - src/data/atomic.py
      - src/learning/models.py
      - src/perception
      - src/rig
      - src/stages/context_gap.py
      - conf/rig
      - models/module_segmenter.pt
      - models/actuator_segmenter.pt
      - models/controller_paper.pt
      - models/controller_ours.pt
    params:
      - context_gap
      - conf/perception_chain.yaml:
          - perception_chain
    outs:
      - reports/learning/context_gap_pairs.json:
          cache: false
    metrics:
      - reports/learning/context_gap.json:
          cache: false

  evaluate:
    # Runs one experiment (conf/exp/<name>.yaml) on the simulated rig: step CSVs, curves, overlays, metrics, MLflow.
    foreach: ${evaluate.experiments}
    do:
      cmd: python -m src.stages.evaluate --exp ${item} --out reports/experiments/${item}
      deps:
        - src/config.py
        - src/tracking.py
        - src/control
        - src/core
        - src/data/atomic.py
        - src/data/capture.py
        - src/data/labelme.py
        - src/experiments/conditions.py
        - src/experiments/config.py
        - src/experiments/metrics.py
        - src/experiments/outputs.py
        - src/experiments/plan.py
        - src/experiments/plots.py
        - src/experiments/recorder.py
        - src/experiments/runner.py
        - src/experiments/single_run.py
        - src/experiments/stops.py
        - src/experiments/targets.py
        - src/experiments/track.py
        - src/experiments/validate.py
        - src/learning/models.py
        - src/perception
        - src/rig
        - src/stages/evaluate.py
        - conf/config.yaml
        - conf/exp/${item}.yaml
        - conf/exp/_base.yaml
        - conf/controller
        - conf/rig
        - models/module_segmenter.pt
        - models/actuator_segmenter.pt
        - models/controller_paper.pt
        - models/controller_paper_noaug.pt
        - models/controller_ours.pt
        - models/controller_ours_2view.pt
        - models/module_segmenter_side.pt
        - models/reconstructor.pt
        - models/reconstructor_ours.pt
      params:
        - profile
        - evaluate
        - conf/perception_chain.yaml:
            - perception_chain
      outs:
        - reports/experiments/${item}/runs
        - reports/experiments/${item}/targets
        - reports/experiments/${item}/figures
        - reports/experiments/${item}/steps.csv
        - reports/experiments/${item}/config.yaml
      metrics:
        - reports/experiments/${item}/metrics.json:
            cache: false
      plots:
        - reports/experiments/${item}/curves:
            x: step
            y: nmse_mean
            cache: false

  report:
    # Puts every experiment beside the paper's figures (SPEC §5) in reports/summary.md, with plots.
    cmd: >-
      python -m src.stages.report --experiments reports/experiments --out reports/summary.md
      --figures reports/figures --capture data/capture/summary.json --learning reports/learning
    deps:
      - src/config.py
      - src/tracking.py
      - src/core/labels.py
      - src/data/atomic.py
      - src/experiments/metrics.py
      - src/experiments/plots.py
      - src/experiments/summary.py
      - src/experiments/summary_data.py
      - src/experiments/summary_figures.py
      - src/experiments/summary_goals.py
      - src/experiments/summary_ours_rows.py
      - src/experiments/summary_paper_rows.py
      - src/experiments/summary_sections.py
      - src/experiments/summary_tables.py
      - src/perception/extractor.py
      - src/stages/report.py
      - reports/experiments
      - data/capture/summary.json
      - reports/learning/controller_paper.json
      - reports/learning/controller_paper_noaug.json
      - reports/learning/controller_ours.json
      - reports/learning/controller_ours_2view.json
      - reports/learning/reconstructor_ours.json
      - reports/learning/reconstructor.json
    outs:
      - reports/summary.md:
          cache: false
    plots:
      - reports/figures:   # the summary's figures (PNG), shown by `dvc plots show` beside the curves
          cache: false
