"""What a controller sees of a frame: the learned segmenters, or the sim's ground truth (the oracle)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from src.perception.extractor import PatchConfig
from src.perception.frames import FrameConfig, silhouettes
from src.perception.pipeline import LearnedPerception, ModuleDetector, Observation, OraclePerception, gt_module_masks
from src.rig.base import Frame

PERCEPTION_KINDS = ("learned", "oracle")


class MissingViewError(ValueError):
    """A frame lacks a camera view the perception needs (a target image from a file has no side view)."""


class FramePerception:
    """One `observe(frame)` for both kinds; `patch` is how module patches are cut (oracle; the learned
    chain takes it from the actuator checkpoint), `module_score_thresh` the learned chain's run-time
    module detection threshold (None: the one recorded at training) and `module_fill_floor` the score down to
    which a known module count is filled (None: no filling), `module_chain_floor` the score down to which the
    count is then completed along the chain (src/perception/chain.py; None: not). `side_frame` adds each module's
    silhouette in the side view, cut in that canonical frame (`Observation.side_masks`): learned, from
    its own module segmenter `side_module_ckpt`; oracle, from the side view's label map. The front view
    sets the module count, so the side view keeps its best that many proposals scoring at least
    `side_score_floor` (None: the module threshold). `frame` is the patch frame the masks are cut in
    (src/perception/frames.py; default: the paper's box windows)."""

    def __init__(self, kind: str, *, module_ckpt: str | Path | None = None, actuator_ckpt: str | Path | None = None,
                 patch: PatchConfig | None = None, module_score_thresh: float | None = None,
                 side_frame: FrameConfig | None = None, side_module_ckpt: str | Path | None = None,
                 frame: FrameConfig | None = None, side_score_floor: float | None = None,
                 module_fill_floor: float | None = None, module_chain_floor: float | None = None) -> None:
        if kind not in PERCEPTION_KINDS:
            raise ValueError(f"perception: {kind!r} is not one of {PERCEPTION_KINDS}")
        self.kind = kind
        self.frame = frame or FrameConfig()  # the frame patches and masks are cut in (box: the paper's)
        if kind == "learned":
            for name, path in (("module segmenter", module_ckpt), ("actuator segmenter", actuator_ckpt)):
                if path is None or not Path(path).is_file():
                    raise FileNotFoundError(f"{path}: {name} checkpoint not found (run `dvc repro`, or set "
                                            f"models_dir=...)")
            self.learned = LearnedPerception(module_ckpt, actuator_ckpt, module_score_thresh=module_score_thresh,
                                             module_fill_floor=module_fill_floor,
                                             module_chain_floor=module_chain_floor)
            self.patch = self.learned.patch
        else:
            if patch is None:
                raise ValueError("oracle perception needs a patch config")
            self.oracle = OraclePerception(patch)
            self.patch = patch
        self.side: ModuleDetector | None = None
        self.side_frame = side_frame
        self.uses_side = side_frame is not None
        if self.uses_side and kind == "learned":
            if side_module_ckpt is None or not Path(side_module_ckpt).is_file():
                raise FileNotFoundError(f"{side_module_ckpt}: side module segmenter checkpoint not found (run "
                                        "`dvc repro`)")
            # every call passes the front's count, so the floor fills in a far module the side segmenter scores low
            self.side = ModuleDetector(side_module_ckpt, self.learned.device, module_score_thresh,
                                       fill_floor=side_score_floor)

    def observe(self, frame: Frame, n_modules: int | None = None) -> Observation:
        """`n_modules`: the robot's module count when known. The learned chain then keeps at most that many
        detections, the best-scoring: on strongly bent chains a stray half-module proposal can pass the
        threshold (0.71–0.73 against ≥ 0.99 for every real module on the structural targets). Fewer modules
        than that still show as a miscount."""
        obs = self._observe_front(frame, n_modules)
        if self.uses_side:
            side = self._side_module_masks(frame, obs.n_modules)
            obs.side_masks = silhouettes(side, self.side_frame, self.patch.size, frame.views["side"])
        return obs

    def _observe_front(self, frame: Frame, n_modules: int | None) -> Observation:
        if self.kind == "learned":
            return self.learned.observe(frame.image, self.frame, keep=n_modules)
        if frame.labels is None:
            raise ValueError("perception=oracle needs ground-truth labels with every image: the sim gives them; "
                             "a target image from a file needs target.labels=PATH")
        return self.oracle.observe(frame.image, frame.labels, self.frame)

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
