"""Targets: a posture's hidden voltages on the rig in use, or the user's own image or voltages.

A posture is a list of [L, C, R] voltage triples repeated down the robot from the base (conf/config.yaml
`postures`). The controller only ever sees the target *image*; the voltages stay here. The noise floor
of the image metric is measured on the target pose: two captures, nothing moved in between.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from src.data.atomic import read_png
from src.data.capture import pose_plan
from src.experiments.metrics import RANDOM, image_mse
from src.rig.base import Frame, Rig

CUSTOM = "custom"


@dataclass
class Target:
    posture: str
    n_modules: int
    frame: Frame  # the target capture: image (and on the sim labels, backbone)
    volts: np.ndarray | None  # the hidden voltages (None for an image target)
    noise_mse: float | None  # MSE between two captures of the target pose (None: unknown)


def posture_volts(postures: dict, name: str, n_modules: int, v_max: float) -> np.ndarray:
    """(n_modules, 3) voltages of posture `name`; errors name the posture and the bad value."""
    if name not in postures:
        raise KeyError(f"posture {name!r} is not defined (postures: {sorted(postures)})")
    pattern = np.asarray(postures[name], float)
    if pattern.ndim != 2 or pattern.shape[1] != 3 or len(pattern) == 0:
        raise ValueError(f"postures.{name}: expected a list of [v_L, v_C, v_R] triples, got {postures[name]!r}")
    if not np.isfinite(pattern).all() or pattern.min() < 0 or pattern.max() > v_max:
        raise ValueError(f"postures.{name}: voltages must lie in [0, {v_max}], got {postures[name]!r}")
    return np.array([pattern[m % len(pattern)] for m in range(n_modules)])


def posture_targets(cfg: dict) -> list[tuple[int, str, np.ndarray]]:
    """(N, posture, hidden volts) of the experiment's named postures at every module count, then its random
    targets: after the named ones, so their places in the plan, and so their noise streams, stay."""
    exp, v_max = cfg["exp"], float(cfg["rig"]["v_max"])
    named = [(n, p, posture_volts(cfg["postures"], p, n, v_max)) for n in exp["module_counts"] for p in exp["postures"]]
    return named + random_targets(exp, v_max)


def random_target_counts(per_n: int | dict | None, module_counts: list[int]) -> dict[int, int]:
    """How many random targets each module count gets: `per_n` as one count for all, or as {N: count}."""
    if isinstance(per_n, dict):
        return {n: int(per_n.get(n, 0)) for n in module_counts}
    return {n: int(per_n or 0) for n in module_counts}


def random_targets(exp: dict, v_max: float) -> list[tuple[int, str, np.ndarray]]:
    """`random_targets.per_n` seeded random poses per module count, drawn as the capture draws its poses (a share
    common to all modules mixed with one per module) from a seed no capture uses, so never trained on. Each N
    draws from its own stream, so a larger count at one N only appends targets there."""
    spec = exp.get("random_targets") or {}
    targets = []
    for n, count in random_target_counts(spec.get("per_n"), list(exp["module_counts"])).items():
        plan = pose_plan(count, [n], v_max, int(spec["seed"]), tuple(spec["coherence"]))
        targets += [(n, f"{RANDOM}_{i:02d}", np.array(s.volts, float)) for i, s in enumerate(plan)]
    return targets


def user_voltages(volts: list, v_max: float) -> np.ndarray:
    """target.voltages: one [v_L, v_C, v_R] per module (1..5 modules)."""
    v = np.asarray(volts, float)
    if v.ndim != 2 or v.shape[1] != 3 or not 1 <= len(v) <= 5:
        raise ValueError(f"target.voltages: expected 1..5 triples [v_L, v_C, v_R], got {volts!r}")
    if not np.isfinite(v).all() or v.min() < 0 or v.max() > v_max:
        raise ValueError(f"target.voltages: every voltage must lie in [0, {v_max}], got {volts!r}")
    return v


def image_frame(image_path: str | Path, labels_path: str | Path | None = None) -> Frame:
    """A target frame from files (target.image, optional target.labels)."""
    image = read_png(image_path)
    labels = None
    if labels_path is not None:
        labels = read_png(labels_path, rgb=False)
        if labels.shape != image.shape[:2]:
            raise ValueError(f"target.labels {labels_path}: {labels.shape} does not match the image "
                             f"{image_path} ({image.shape[:2]})")
    return Frame(image=image, volts=np.zeros((0, 3)), labels=labels)


def capture_target(rig: Rig, posture: str, volts: np.ndarray, seed: list[int]) -> Target:
    """Put the robot in the target pose, capture it, and capture it again for the noise floor."""
    rig.reseed(seed)
    frame = rig.step(volts)
    again = rig.capture()
    return Target(posture, rig.n_modules, frame, np.asarray(volts, float), image_mse(frame.image, again.image))
