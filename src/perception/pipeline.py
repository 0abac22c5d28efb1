"""Whole-body image → per-module L/C/R masks: module segmenter, extractor, actuator segmenter.

`LearnedPerception` runs the two trained segmenters (all patches of one image in one batched call);
`OraclePerception` computes the same outputs from the sim's ground-truth label map, so experiments
can tell perception error from control error. Both return an `Observation`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from src.perception.actuator_masks import order_masks
from src.perception.extractor import (
    PatchConfig,
    crop_maps,
    extract_patches,
    mask_box,
    sort_top_to_bottom,
    suppress_contained,
)
from src.perception.segmenter import default_device, load_segmenter
from src.perception.train import predict
from src.rig import labels as L


@dataclass
class Observation:
    """Per-module perception of one image, modules ordered top to bottom."""

    boxes: np.ndarray  # (N, 4) module boxes in image pixels
    windows: np.ndarray  # (N, 3) square crop windows (x0, y0, side)
    patches: np.ndarray  # (N, S, S, 3) uint8
    masks: np.ndarray  # (N, 3, S, S) bool, channels left/center/right
    found: np.ndarray  # (N, 3) bool, False where a channel could not be formed

    @property
    def n_modules(self) -> int:
        return len(self.boxes)


def empty_observation(size: int) -> Observation:
    return Observation(np.zeros((0, 4)), np.zeros((0, 3)), np.zeros((0, size, size, 3), np.uint8),
                       np.zeros((0, 3, size, size), bool), np.zeros((0, 3), bool))


class LearnedPerception:
    """The two segmenters from their checkpoints; the actuator checkpoint carries the patch config.

    `module_score_thresh` overrides the module detection threshold recorded at training time (a
    run-time choice: on strongly bent chains a stray half-module proposal scores 0.5–0.65 while
    every real module scores ≥ 0.97).
    """

    def __init__(self, module_ckpt: str | Path, actuator_ckpt: str | Path, device: str | None = None,
                 module_score_thresh: float | None = None) -> None:
        self.device = torch.device(device) if device else default_device()
        self.module_model, self.module_cfg = load_segmenter(module_ckpt, self.device)
        self.actuator_model, self.actuator_cfg = load_segmenter(actuator_ckpt, self.device)
        self.patch = PatchConfig.from_dict(self.actuator_cfg["patch"])
        self.module_score = float(module_score_thresh if module_score_thresh is not None
                                  else self.module_cfg["score_thresh"])
        self.mask_cfg = self.actuator_cfg["actuator_masks"]

    def detect_modules(self, image: np.ndarray) -> np.ndarray:
        """Module boxes, top to bottom."""
        det = predict(self.module_model, [image], self.device)[0]
        confident = det["scores"] >= self.module_score
        boxes, scores = det["boxes"][confident], det["scores"][confident]
        boxes = boxes[suppress_contained(boxes, scores)]
        return boxes[sort_top_to_bottom(boxes)]

    def observe(self, image: np.ndarray) -> Observation:
        boxes = self.detect_modules(image)
        if len(boxes) == 0:
            return empty_observation(self.patch.size)
        patches, windows = extract_patches(image, boxes, self.patch)
        dets = predict(self.actuator_model, list(patches), self.device)  # one batched call
        masks = np.zeros((len(boxes), 3, self.patch.size, self.patch.size), bool)
        found = np.zeros((len(boxes), 3), bool)
        for i, d in enumerate(dets):
            masks[i], found[i] = order_masks(d["masks"], d["scores"], d["labels"],
                                             float(self.mask_cfg["score_thresh"]), int(self.mask_cfg["min_area_px"]))
        return Observation(boxes, windows, patches, masks, found)


def gt_module_boxes(labels: np.ndarray) -> tuple[list[int], np.ndarray]:
    """Visible modules and their boxes from a label map, top to bottom."""
    modules, boxes = [], []
    for m in L.modules_present(labels):
        box = mask_box(L.module_mask(labels, m))
        if box is not None:
            modules.append(m)
            boxes.append(box)
    boxes = np.array(boxes).reshape(-1, 4)
    order = sort_top_to_bottom(boxes)
    return [modules[i] for i in order], boxes[order]


def gt_patch_masks(labels: np.ndarray, modules: list[int], windows: np.ndarray, size: int) -> np.ndarray:
    """(N, 3, S, S) bool ground-truth muscle masks of each module, cut with its window."""
    label_patches = crop_maps(labels, windows, size)
    return np.stack([[label_patches[i] == L.muscle_code(m, c) for c in range(3)]
                     for i, m in enumerate(modules)]).reshape(len(modules), 3, size, size)


class OraclePerception:
    """The same outputs from ground truth: true module boxes and true muscle masks."""

    def __init__(self, patch: PatchConfig) -> None:
        self.patch = patch

    def observe(self, image: np.ndarray, labels: np.ndarray) -> Observation:
        if labels is None:
            raise ValueError("oracle perception needs the sim's ground-truth labels (rig=sim)")
        modules, boxes = gt_module_boxes(labels)
        if not modules:
            return empty_observation(self.patch.size)
        patches, windows = extract_patches(image, boxes, self.patch)
        masks = gt_patch_masks(labels, modules, windows, self.patch.size)
        found = masks.reshape(len(modules), 3, -1).any(-1)
        return Observation(boxes, windows, patches, masks, found)
