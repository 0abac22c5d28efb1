"""What a controller sees of a frame: the learned segmenters, or the sim's ground truth (the oracle)."""

from __future__ import annotations

from pathlib import Path

from src.perception.extractor import PatchConfig
from src.perception.pipeline import LearnedPerception, Observation, OraclePerception
from src.rig.base import Frame

PERCEPTION_KINDS = ("learned", "oracle")


class FramePerception:
    """One `observe(frame)` for both kinds; `patch` is how module patches are cut (oracle; the learned
    chain takes it from the actuator checkpoint), `module_score_thresh` the learned chain's run-time
    module detection threshold (None: the one recorded at training)."""

    def __init__(self, kind: str, *, module_ckpt: str | Path | None = None, actuator_ckpt: str | Path | None = None,
                 patch: PatchConfig | None = None, module_score_thresh: float | None = None) -> None:
        if kind not in PERCEPTION_KINDS:
            raise ValueError(f"perception: {kind!r} is not one of {PERCEPTION_KINDS}")
        self.kind = kind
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

    def observe(self, frame: Frame) -> Observation:
        if self.kind == "learned":
            return self.learned.observe(frame.image)
        if frame.labels is None:
            raise ValueError("perception=oracle needs ground-truth labels with every image: the sim gives them; "
                             "a target image from a file needs target.labels=PATH")
        return self.oracle.observe(frame.image, frame.labels)
