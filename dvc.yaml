# Each stage reads its own section of params.yaml; `make smoke` runs this file on the smoke profile.
stages:
  capture:
    # Captures the single-module voltage grid and random N = 1..5 poses on the rig in use.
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
  coco_modules:
    # Converts the pose images' LabelMe annotations into COCO for the module segmenter.
    cmd: >-
      python -m src.stages.labelme_to_coco --dataset coco_modules
      --input data/capture/poses --out data/coco/modules
    deps:
      - src/stages/labelme_to_coco.py
      - src/data/coco.py
      - data/capture/poses
    params:
      - coco_modules
    outs:
      - data/coco/modules
