# Each stage reads its own section of params.yaml; `make smoke` runs this file on the smoke profile.
stages:
  capture:
    # Captures the single-module voltage grid, random N = 1..5 poses and held-out poses on the rig in use.
    cmd: python -m src.stages.capture --out data/capture
    deps:
      - src/stages/capture.py
      - src/data
      - src/rig
      - conf/rig
    params:
      - profile
      - capture
      - smoke.capture
    outs:
      - data/capture:
          persist: true   # kept across a killed run so the rerun resumes

  coco:
    # Converts LabelMe annotations into COCO train/val files for a segmenter.
    foreach:
      modules: {input: data/capture/poses}
      heldout_modules: {input: data/capture/heldout}
      actuators: {input: data/actuator_patches/patches}
      heldout_actuators: {input: data/actuator_patches_heldout/patches}
    do:
      cmd: python -m src.stages.labelme_to_coco --dataset coco_${key} --input ${item.input} --out data/coco/${key}
      deps:
        - src/stages/labelme_to_coco.py
        - src/data/coco.py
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
      - src/stages/train_segmenter.py
      - src/perception/segmenter.py
      - src/perception/train.py
      - data/coco/modules
    params:
      - module_segmenter
      - smoke.module_segmenter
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
        - src/stages/actuator_patches.py
        - src/perception/extractor.py
        - models/module_segmenter.pt
        - ${item.poses}
      params:
        - patches
        - ${key}
        - smoke.${key}
      outs:
        - ${item.out}

  actuator_segmenter:
    # Trains the actuator segmenter (Mask R-CNN, left/center/right) on the extractor's patches.
    cmd: >-
      python -m src.stages.train_segmenter --name actuator_segmenter --patches --coco data/coco/actuators
      --out models/actuator_segmenter.pt --report reports/segmenters
    deps:
      - src/stages/train_segmenter.py
      - src/perception/segmenter.py
      - src/perception/train.py
      - data/coco/actuators
    params:
      - patches
      - actuator_segmenter
      - smoke.actuator_segmenter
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
    # Measures both segmenters and the whole perception chain on held-out captures.
    cmd: python -m src.stages.evaluate_perception --out reports/segmenters/metrics.json
    deps:
      - src/stages/evaluate_perception.py
      - src/perception
      - models/module_segmenter.pt
      - models/actuator_segmenter.pt
      - data/coco/heldout_modules
      - data/coco/heldout_actuators
      - data/capture/heldout
    metrics:
      - reports/segmenters/metrics.json:
          cache: false
