"""Controller variants are configuration (conf/controller/*.yaml): this turns one into a controller.

    kind: learned   the paper's WholeBodyController (checkpoint, perception, reconstruct, reconstructor, gain;
                    servo: a closed-loop correction of its step, src/control/servo.py;
                    backtrack: a step that moved the robot's outline away from the target's taken back,
                    src/control/backtrack.py)
    kind: ibvs      the baseline BroydenIBVS (perception, gain, probe_v, damping, max_step_v)

Checkpoint names are relative to `models_dir`, where the segmenters and the reconstructor live too
(and `module_segmenter_side.pt` for a controller trained with the side view).
"""

from __future__ import annotations

import inspect
from pathlib import Path

from src.config import load_perception_chain
from src.control.backtrack import StepBacktrack
from src.control.controller import VisualController, WholeBodyController
from src.control.ibvs import BroydenIBVS
from src.control.perception import FramePerception
from src.control.servo import SecantServo
from src.data.atomic import LoadError
from src.learning.models import MaskFiller, VoltageEstimator
from src.perception.extractor import PatchConfig
from src.perception.frames import FrameConfig

KEYS = {
    "learned": {"kind", "checkpoint", "perception", "reconstruct", "reconstructor", "gain", "target_in_current_base",
                "null_step_weight", "gain_decay_steps", "servo", "backtrack"},
    "ibvs": {"kind", "perception", "gain", "probe_v", "damping", "max_step_v"},
}
REQUIRED = {"learned": {"kind", "checkpoint", "perception", "reconstruct"}, "ibvs": KEYS["ibvs"]}


def learned_perception_choices(chain: dict) -> dict:
    """The learned chain's run-time choices (`perception_chain` of the experiment's config) as `FramePerception`
    keywords."""
    return {"module_score_thresh": float(chain["module_score_thresh"]),
            "module_fill_floor": float(chain["module_fill_floor"]),
            "module_chain_floor": None if chain["module_chain_floor"] is None else float(chain["module_chain_floor"]),
            "side_score_floor": float(chain["side_module_score_floor"])}


def _perception(kind: str, models: Path, patch: PatchConfig, chain: dict, cache: dict,
                frame: FrameConfig | None = None, side_frame: FrameConfig | None = None) -> FramePerception:
    """Variants that perceive alike share one perception (the segmenters load once)."""
    key = ((kind, str(models)) if kind == "learned" else (kind, patch)) + (frame, side_frame)
    if key not in cache:
        choices = learned_perception_choices(chain) if kind == "learned" else {}
        cache[key] = FramePerception(kind, module_ckpt=models / "module_segmenter.pt",
                                     actuator_ckpt=models / "actuator_segmenter.pt", patch=patch, frame=frame,
                                     side_frame=side_frame, side_module_ckpt=models / "module_segmenter_side.pt",
                                     **choices)
    return cache[key]


def build_controller(name: str, variant: dict, *, models_dir: str | Path, v_max: float,
                     perception: str | None = None, drop_channel: int | None = None,
                     cache: dict | None = None, perception_chain: dict | None = None) -> VisualController:
    """The controller `variant` describes; `perception` (learned/oracle) overrides the variant's.

    `perception_chain`: the learned chain's settings (an experiment's `perception_chain`); by default
    conf/perception_chain.yaml's."""
    kind = variant.get("kind")
    if kind not in KEYS:
        raise ValueError(f"controller {name!r}: kind {kind!r} is not one of {sorted(KEYS)}")
    unknown = set(variant) - KEYS[kind]
    if unknown:
        raise ValueError(f"controller {name!r}: unknown keys {sorted(unknown)} for kind {kind} "
                         f"(expected {sorted(KEYS[kind])})")
    missing = REQUIRED[kind] - set(variant) - ({"perception"} if perception else set())
    if missing:
        raise ValueError(f"controller {name!r}: missing keys {sorted(missing)} for kind {kind}")
    for key in ("checkpoint", "reconstructor"):  # a file name under models_dir; null: absent (the default)
        if variant.get(key) is not None and (not isinstance(variant[key], str) or not variant[key].strip()):
            raise ValueError(f"controller {name!r}: {key} must name a file under models_dir, got {variant[key]!r}")
    try:
        chain = load_perception_chain() if perception_chain is None else perception_chain
        return _build(name, kind, variant, Path(models_dir), v_max, perception or variant["perception"],
                      drop_channel, chain, {} if cache is None else cache)
    except LoadError as e:  # the file is named already; say which variant wanted it
        raise LoadError(f"controller {name!r}: {e}") from e
    except FileNotFoundError as e:
        raise FileNotFoundError(f"controller {name!r}: {e}") from e


def _settings(variant_name: str, key: str, cls: type, settings: dict | None, v_max: float, **fixed):
    """`cls(v_max, **fixed, **settings)` from a variant's `key` mapping of numbers (None when it has none)."""
    if settings is None:
        return None
    keys = set(inspect.signature(cls).parameters) - {"v_max", *fixed}
    if not isinstance(settings, dict) or set(settings) - keys:
        raise ValueError(f"controller {variant_name!r}: {key} must be a mapping of {sorted(keys)}, got {settings!r}")
    return cls(v_max, **fixed, **{k: float(v) for k, v in settings.items()})


def _build(name: str, kind: str, variant: dict, models: Path, v_max: float, perception_kind: str,
           drop_channel: int | None, chain: dict, cache: dict) -> VisualController:
    if kind == "learned":
        predictor = VoltageEstimator.load(models / variant["checkpoint"])
        # the predictor's patches must be cut the way its training patches were: the checkpoint says how
        patch = PatchConfig.from_dict(predictor.meta["patch"])
        filler = MaskFiller.load(models / (variant.get("reconstructor") or "reconstructor.pt")) \
            if variant["reconstruct"] else None
        frame = FrameConfig.from_dict(predictor.meta.get("frame"))  # masks cut the way its training masks were
        side = predictor.meta.get("side_frame")  # trained with the side camera's silhouettes (ours_2view)
        side_frame = FrameConfig.from_dict(side) if side else None
        perception = _perception(perception_kind, models, patch, chain, cache, frame, side_frame)
        return WholeBodyController(perception, predictor, filler=filler,
                                   gain=variant.get("gain"), v_max=v_max, drop_channel=drop_channel,
                                   target_in_current_base=bool(variant.get("target_in_current_base", False)),
                                   null_step_weight=float(variant.get("null_step_weight") or 0.0),
                                   gain_decay_steps=variant.get("gain_decay_steps"),
                                   servo=_settings(name, "servo", SecantServo, variant.get("servo"), v_max, name=name),
                                   backtrack=_settings(name, "backtrack", StepBacktrack, variant.get("backtrack"),
                                                       v_max), name=name)
    if drop_channel is not None:
        raise ValueError(f"controller {name!r}: mask_drop applies to learned controllers only")
    patch = PatchConfig.from_dict(chain["patches"])  # used by the oracle only
    return BroydenIBVS(_perception(perception_kind, models, patch, chain, cache), v_max, gain=variant["gain"],
                       probe_v=variant["probe_v"], damping=variant["damping"], max_step_v=variant["max_step_v"],
                       name=name)
