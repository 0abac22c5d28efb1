"""Whole-body image → per-module L/C/R masks: module segmenter, extractor, actuator segmenter.

`LearnedPerception` runs the two trained segmenters (all patches of one image in one batched call);
`OraclePerception` computes the same outputs from the sim's ground-truth label map, so experiments
can tell perception error from control error. Both return an `Observation`, with the patches cut in
the paper's box windows or, given a canonical `FrameConfig`, in canonical module frames
(src/perception/frames.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from src.core import labels as L
from src.perception.actuator_masks import order_masks
from src.perception.chain import complete_chain
from src.perception.extractor import (
    PatchConfig,
    background_color,
    crop_maps,
    extract_patches,
    mask_box,
    sort_top_to_bottom,
    suppress_contained,
)
from src.perception.frames import FrameConfig, canonical_matrices, canonical_patches, keep_masks
from src.perception.segmenter import default_device, load_segmenter
from src.perception.train import predict


@dataclass
class Observation:
    """Per-module perception of one image, modules ordered top to bottom."""

    boxes: np.ndarray  # (N, 4) module boxes in image pixels
    windows: np.ndarray | None  # (N, 3) square crop windows (x0, y0, side); None in canonical frames
    patches: np.ndarray  # (N, S, S, 3) uint8
    masks: np.ndarray  # (N, 3, S, S) bool, channels left/center/right
    found: np.ndarray  # (N, 3) bool, False where a channel could not be formed
    module_masks: np.ndarray | None = None  # (N, H, W) bool instance masks in the image (canonical frames)
    side_masks: np.ndarray | None = None  # (M, 1, S, S) the side view's module silhouettes (two-view variant)
    frame: str = "box"  # the frame patches and masks are in: box | canonical
    matrices: np.ndarray | None = None  # (N, 2, 3) image -> patch affines (canonical frames)

    @property
    def n_modules(self) -> int:
        return len(self.boxes)


def empty_observation(size: int) -> Observation:
    return Observation(np.zeros((0, 4)), np.zeros((0, 3)), np.zeros((0, size, size, 3), np.uint8),
                       np.zeros((0, 3, size, size), bool), np.zeros((0, 3), bool), np.zeros((0, 1, 1), bool))


class ModuleDetector:
    """The module segmenter alone: module boxes and instance masks in an image, top to bottom.

    `score_thresh` overrides the detection threshold recorded at training time (a run-time choice: on
    strongly bent chains a stray half-module proposal scores 0.5–0.65 while every real module scores
    ≥ 0.97). `fill_floor`: when the module count is known (`keep`) and fewer modules pass the threshold,
    the best proposals down to this score fill the count; they never displace one that passed. `chain_floor`:
    if the count is still short, proposals down to this score that complete the chain (src/perception/chain.py)
    fill the rest.
    """

    def __init__(self, ckpt: str | Path, device: torch.device, score_thresh: float | None = None,
                 fill_floor: float | None = None, chain_floor: float | None = None) -> None:
        self.device = device
        self.model, self.cfg = load_segmenter(ckpt, device)
        self.score = float(score_thresh if score_thresh is not None else self.cfg["score_thresh"])
        self.fill_floor = None if fill_floor is None else float(fill_floor)
        self.chain_floor = None if chain_floor is None else float(chain_floor)

    def detect(self, image: np.ndarray, keep: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Module boxes (N, 4) and instance masks (N, H, W) bool, top to bottom.

        Masks are made disjoint (each pixel goes to the module of highest probability above 0.5), so two
        neighbours meet along one line: the plate between them, which the canonical frame is fitted to.
        `keep`: at most this many modules, the best-scoring (a second view whose module count the front
        view has already set).
        """
        det = predict(self.model, [image], self.device)[0]
        # best first, so the proposals under the threshold come after every one that passed it, and only fill
        floor = self.score if keep is None or self.fill_floor is None else min(self.score, self.fill_floor)
        confident = np.flatnonzero(det["scores"] >= floor)
        kept = confident[suppress_contained(det["boxes"][confident], det["scores"][confident])[:keep]]
        if keep is not None and self.chain_floor is not None and len(kept) < keep:
            weak = np.setdiff1d(np.flatnonzero(det["scores"] >= self.chain_floor), kept)
            added = complete_chain(det["boxes"][kept], det["boxes"][weak], det["scores"][weak], keep)
            kept = np.concatenate([kept, weak[added]]).astype(int)
        boxes, probs = det["boxes"][kept], det["masks"][kept]
        order = sort_top_to_bottom(boxes)
        boxes, probs = boxes[order], probs[order]
        if len(probs) == 0:
            return boxes, np.zeros((0,) + image.shape[:2], bool)
        owner = probs.argmax(0)
        masks = (probs > 0.5) & (owner[None] == np.arange(len(probs))[:, None, None])
        return boxes, masks


class LearnedPerception:
    """The two segmenters from their checkpoints; the actuator checkpoint carries the patch config.

    `module_score_thresh`, `module_fill_floor`, `module_chain_floor`: the module detector's run-time threshold and
    the scores down to which a known module count is filled, then completed along the chain (see `ModuleDetector`).
    """

    def __init__(self, module_ckpt: str | Path, actuator_ckpt: str | Path, device: str | None = None,
                 module_score_thresh: float | None = None, module_fill_floor: float | None = None,
                 module_chain_floor: float | None = None) -> None:
        self.device = torch.device(device) if device else default_device()
        self.modules = ModuleDetector(module_ckpt, self.device, module_score_thresh, module_fill_floor,
                                      module_chain_floor)
        self.module_score = self.modules.score
        self.actuator_model, self.actuator_cfg = load_segmenter(actuator_ckpt, self.device)
        self.patch = PatchConfig.from_dict(self.actuator_cfg["patch"])
        self.mask_cfg = self.actuator_cfg["actuator_masks"]

    def detect_modules(self, image: np.ndarray, keep: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Module boxes (N, 4) and instance masks (N, H, W) bool, top to bottom; at most `keep`, the best."""
        return self.modules.detect(image, keep)

    def observe(self, image: np.ndarray, frame: FrameConfig | None = None, keep: int | None = None) -> Observation:
        """`keep`: the robot's module count when it is known; a stray proposal beyond it is dropped before the
        masks are made disjoint and the canonical frames fitted (see `ModuleDetector.detect`)."""
        boxes, module_masks = self.detect_modules(image, keep)
        if len(boxes) == 0:
            return empty_observation(self.patch.size)
        size, windows, mats, keep_px = self.patch.size, None, None, None
        if frame is None or frame.kind == "box":
            patches, windows = extract_patches(image, boxes, self.patch)
        else:
            mats = canonical_matrices(module_masks, frame, size, image)
            seen, seen_masks, to_seen = image, module_masks, None
            if mats[0, 1, 0] != 0.0:  # module 1 not level: the mount shows the camera rolled (frames.mount_roll)
                seen, to_seen, seen_masks, boxes, module_masks = self._look_level(image, mats, keep)
                if len(seen_masks) == 0:
                    return empty_observation(size)
                mats = canonical_matrices(seen_masks, frame, size, seen)
            keep_px = keep_masks(seen_masks, mats, frame, size)
            patches = canonical_patches(seen, mats, keep_px, background_color(seen))
            if to_seen is not None:  # patches were cut from the levelled image; matrices map the camera's
                mats = np.einsum("nij,jk->nik", mats, np.vstack([to_seen, [0.0, 0.0, 1.0]]))
        dets = predict(self.actuator_model, list(patches), self.device)  # one batched call
        masks = np.zeros((len(boxes), 3, size, size), bool)
        found = np.zeros((len(boxes), 3), bool)
        for i, d in enumerate(dets):
            masks[i], found[i] = order_masks(d["masks"], d["scores"], d["labels"],
                                             float(self.mask_cfg["score_thresh"]), int(self.mask_cfg["min_area_px"]))
        if keep_px is not None:  # neighbours never count, even if the segmenter reaches into the blend
            masks &= keep_px[:, None]
            found &= masks.reshape(len(masks), 3, -1).any(-1)
        return Observation(boxes, windows, patches, masks, found, module_masks,
                           frame="box" if mats is None else "canonical", matrices=mats)

    def _look_level(self, image: np.ndarray, mats: np.ndarray, keep: int | None) -> tuple[np.ndarray, ...]:
        """Both segmenters were trained on a level camera, and at a 30° roll the module masks' tops come out
        ragged enough to shift module 1's base by pixels. So turn the image level about its centre (by module
        1's base angle, the mount's roll) and look again: (levelled image, the 2×3 camera image → levelled
        affine, module masks in the levelled image, and the boxes and masks back in the camera's image)."""
        h, w = image.shape[:2]
        base_angle = -np.degrees(np.arctan2(mats[0, 1, 0], mats[0, 0, 0]))  # canonical_matrix turns by −angle
        to_seen = cv2.getRotationMatrix2D((w / 2.0, h / 2.0), float(base_angle), 1.0)
        seen = cv2.warpAffine(image, to_seen, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        seen_masks = self.detect_modules(seen, keep)[1]
        back = cv2.invertAffineTransform(to_seen)
        masks = np.stack([cv2.warpAffine(m.astype(np.uint8), back, (w, h), flags=cv2.INTER_NEAREST) > 0
                          for m in seen_masks]).reshape(len(seen_masks), h, w)
        boxes = np.array([mask_box(m) if m.any() else (0.0, 0.0, 0.0, 0.0) for m in masks], float).reshape(-1, 4)
        return seen, to_seen, seen_masks, boxes, masks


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


def gt_module_masks(labels: np.ndarray) -> np.ndarray:
    """(N, H, W) bool instance masks of the visible modules in a label map, top to bottom."""
    modules, _ = gt_module_boxes(labels)
    return np.stack([L.module_mask(labels, m) for m in modules]) if modules else np.zeros((0,) + labels.shape, bool)


def gt_patch_masks(labels: np.ndarray, modules: list[int], windows: np.ndarray, size: int) -> np.ndarray:
    """(N, 3, S, S) bool ground-truth muscle masks of each module, cut with its window."""
    label_patches = crop_maps(labels, windows, size)
    return np.stack([[label_patches[i] == L.muscle_code(m, c) for c in range(3)]
                     for i, m in enumerate(modules)]).reshape(len(modules), 3, size, size)


class OraclePerception:
    """The same outputs from ground truth: true module boxes and true muscle masks."""

    def __init__(self, patch: PatchConfig) -> None:
        self.patch = patch

    def observe(self, image: np.ndarray, labels: np.ndarray, frame: FrameConfig | None = None) -> Observation:
        if labels is None:
            raise ValueError("oracle perception needs the sim's ground-truth labels (rig=sim)")
        modules, boxes = gt_module_boxes(labels)
        if not modules:
            return empty_observation(self.patch.size)
        size = self.patch.size
        module_masks = np.stack([L.module_mask(labels, m) for m in modules])
        if frame is None or frame.kind == "box":
            patches, windows = extract_patches(image, boxes, self.patch)
            masks = gt_patch_masks(labels, modules, windows, size)
            mats = None
        else:
            windows, mats = None, canonical_matrices(module_masks, frame, size, image)
            patches = canonical_patches(image, mats, keep_masks(module_masks, mats, frame, size),
                                        background_color(image))
            cut = [cv2.warpAffine(labels, a, (size, size), flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                                  borderValue=0) for a in mats]
            masks = np.stack([[cut[i] == L.muscle_code(m, c) for c in range(3)] for i, m in enumerate(modules)])
        found = masks.reshape(len(modules), 3, -1).any(-1)
        return Observation(boxes, windows, patches, masks, found, module_masks,
                           frame="box" if mats is None else "canonical", matrices=mats)
