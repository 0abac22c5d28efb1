"""What a controller sees of a frame: the learned segmenters, or the sim's ground truth (the oracle)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from src.perception.extractor import PatchConfig
from src.perception.frames import FrameConfig, foreshortening, frame_bases, silhouettes
from src.perception.pipeline import (
    LearnedPerception,
    ModuleDetector,
    Observation,
    OraclePerception,
    gt_module_boxes,
    gt_module_masks,
)
from src.rig.base import Frame

PERCEPTION_KINDS = ("learned", "oracle")


class MissingViewError(ValueError):
    """A frame lacks a camera view the perception needs (a target image from a file has no side view)."""


class FramePerception:
    """One `observe(frame)` for both kinds; `patch` is how module patches are cut (oracle; the learned
    chain takes it from the actuator checkpoint), `module_score_thresh` the learned chain's run-time
    module detection threshold (None: the one recorded at training). `side_frame` adds each module's
    silhouette in the side view, cut in that canonical frame (`Observation.side_masks`): learned, from
    its own module segmenter `side_module_ckpt`; oracle, from the side view's label map. `frame` is the
    patch frame the masks are cut in (src/perception/frames.py; default: the paper's box windows).
    `foreshortening` (two views, canonical frames): each view's patch is stretched back to full length by
    the base tilt the other view sees (`frames.foreshortening`)."""

    def __init__(self, kind: str, *, module_ckpt: str | Path | None = None, actuator_ckpt: str | Path | None = None,
                 patch: PatchConfig | None = None, module_score_thresh: float | None = None,
                 side_frame: FrameConfig | None = None, side_module_ckpt: str | Path | None = None,
                 frame: FrameConfig | None = None, foreshortening: bool = False) -> None:
        if kind not in PERCEPTION_KINDS:
            raise ValueError(f"perception: {kind!r} is not one of {PERCEPTION_KINDS}")
        self.kind = kind
        self.frame = frame or FrameConfig()  # the frame patches and masks are cut in (box: the paper's)
        if kind == "learned":
            for name, path in (("module segmenter", module_ckpt), ("actuator segmenter", actuator_ckpt)):
                if path is None or not Path(path).is_file():
                    raise FileNotFoundError(f"{path}: {name} checkpoint not found (run `dvc repro`, or set "
                                            f"models_dir=...)")
            self.learned = LearnedPerception(module_ckpt, actuator_ckpt, module_score_thresh=module_score_thresh)
            self.patch = self.learned.patch
        else:
            if patch is None:
                raise ValueError("oracle perception needs a patch config")
            self.oracle = OraclePerception(patch)
            self.patch = patch
        self.side: ModuleDetector | None = None
        self.side_frame = side_frame
        self.uses_side = side_frame is not None
        two_canonical = self.uses_side and self.frame.kind == side_frame.kind == "canonical"
        if foreshortening and not two_canonical:
            raise ValueError("foreshortening needs two views in canonical frames (frame and side_frame canonical)")
        self.foreshortening = foreshortening
        if self.uses_side and kind == "learned":
            if side_module_ckpt is None or not Path(side_module_ckpt).is_file():
                raise FileNotFoundError(f"{side_module_ckpt}: side module segmenter checkpoint not found (run "
                                        "`dvc repro`)")
            self.side = ModuleDetector(side_module_ckpt, self.learned.device, module_score_thresh)

    def observe(self, frame: Frame) -> Observation:
        if not self.uses_side:
            return self._observe_front(frame)
        front = self._front_modules(frame)
        side = self._side_module_masks(frame, len(front[1]))
        front_stretch = side_stretch = None
        if self.foreshortening and len(side) == len(front[1]) > 0:
            _, front_angles = frame_bases(front[1], self.frame, frame.image)
            _, side_angles = frame_bases(side, self.side_frame, frame.views["side"])
            front_stretch, side_stretch = foreshortening(front_angles, side_angles)
        obs = self._observe_front(frame, front, front_stretch)
        obs.side_masks = silhouettes(side, self.side_frame, self.patch.size, frame.views["side"], side_stretch)
        return obs

    def _front_modules(self, frame: Frame) -> tuple[np.ndarray, np.ndarray]:
        """Front-view module boxes and masks, top to bottom."""
        if self.kind == "learned":
            return self.learned.detect_modules(frame.image)
        labels = self._labels(frame)
        return gt_module_boxes(labels)[1], gt_module_masks(labels)

    @staticmethod
    def _labels(frame: Frame) -> np.ndarray:
        if frame.labels is None:
            raise ValueError("perception=oracle needs ground-truth labels with every image: the sim gives them; "
                             "a target image from a file needs target.labels=PATH")
        return frame.labels

    def _observe_front(self, frame: Frame, modules: tuple[np.ndarray, np.ndarray] | None = None,
                       stretch: np.ndarray | None = None) -> Observation:
        if self.kind == "learned":
            return self.learned.observe(frame.image, self.frame, modules=modules, stretch=stretch)
        return self.oracle.observe(frame.image, self._labels(frame), self.frame, stretch)

    def _side_module_masks(self, frame: Frame, n_front: int) -> np.ndarray:
        """The side view's module masks; the front view sets the count, so only its best `n_front` are kept
        (a bent chain seen from the side can raise a stray half-module proposal)."""
        if "side" not in frame.views:
            raise MissingViewError("this controller needs the side view, the image has none (the sim renders it with "
                                   "camera.side_view=true; a target image from a file has only the front view)")
        if self.side is not None:
            return self.side.detect(frame.views["side"], keep=n_front)[1]
        labels = frame.view_labels.get("side")
        if labels is None:
            raise ValueError("perception=oracle needs the side view's ground-truth labels (the sim gives them)")
        return gt_module_masks(labels)
