"""Geometric augmentation of single-module mask pairs, with ranges measured on the chain.

Downstream modules appear rotated and shifted in their patches by the bends above them. The
augmentation emulates that on single-module data: each pair is copied `factor` times (copy 0 is the
original), every other copy rotated and translated by one random affine applied identically to the
three channels (nearest neighbour, so masks stay binary); an optional scale jitter emulates depth
motion. The ranges come from `measure_pose_geometry`: how tilted and off-centre modules really are
in their patches across the multi-module pose captures.
"""

from __future__ import annotations

import fnmatch
import math

import albumentations as A
import cv2
import numpy as np
from tqdm import tqdm

from src.learning.maskset import MaskSet


def module_geometry(union: np.ndarray) -> tuple[float, float, float, float] | None:
    """(tilt_deg, dx, dy, sqrt_area) of a module's mask in its patch; tilt is 0 for an upright module,
    dx/dy the centroid's offset from the patch centre as a fraction of the patch side."""
    ys, xs = np.nonzero(union)
    if len(xs) < 20:
        return None
    size = union.shape[-1]
    x, y = xs - xs.mean(), ys - ys.mean()
    angle = 0.5 * math.degrees(math.atan2(2 * (x * y).mean(), (x * x).mean() - (y * y).mean()))
    tilt = angle % 180.0 - 90.0  # principal axis relative to vertical, in [-90, 90)
    return tilt, (xs.mean() + 0.5) / size - 0.5, (ys.mean() + 0.5) / size - 0.5, math.sqrt(len(xs))


def summarize(values: np.ndarray) -> dict:
    a = np.abs(np.asarray(values, float))
    if len(a) == 0:
        return {"n": 0}
    stats = {f"p{q}": round(float(np.percentile(a, q)), 3) for q in (1, 50, 95, 99)}
    return {"n": int(len(a)), **stats, "max": round(float(a.max()), 3)}


def geometry_stats(unions: list[np.ndarray]) -> dict:
    geo = np.array([g for g in (module_geometry(u) for u in unions) if g is not None]).reshape(-1, 4)
    return {"tilt_deg": summarize(geo[:, 0]), "offset_x": summarize(geo[:, 1]), "offset_y": summarize(geo[:, 2]),
            "sqrt_area_px": summarize(geo[:, 3])}


def choose_ranges(measured: dict, single: dict) -> dict:
    """Rotation and translation that cover the chain's p99 beyond what single modules already show."""
    rot = measured["tilt_deg"]["p99"]
    shift = max(measured["offset_x"]["p99"], measured["offset_y"]["p99"]) - \
        min(single["offset_x"]["p99"], single["offset_y"]["p99"])
    return {"rotation_deg": float(5 * math.ceil(rot / 5)),
            "translate_frac": round(max(0.01, math.ceil(100 * shift) / 100), 2)}


def choose_ranges_canonical(measured: dict, single: dict, base_line_error_deg: dict) -> dict:
    """Canonical frames: rotate by the base line's error (p99, at least 2°), shift by the chain's extra
    offset, and scale by how far the chain modules' apparent size reaches beyond the single modules'
    (p1 and p99 of sqrt(area); depth bending moves a module toward or away from the camera, while the
    single modules' own spread is shortening, which the network must keep reading)."""
    shift = max(measured["offset_x"]["p99"] - single["offset_x"]["p99"],
                measured["offset_y"]["p99"] - single["offset_y"]["p99"])
    size_spread = measured["sqrt_area_px"]["p99"] / max(single["sqrt_area_px"]["p99"], 1e-9) - 1.0
    low_spread = 1.0 - measured["sqrt_area_px"]["p1"] / max(single["sqrt_area_px"]["p1"], 1e-9)
    spread = max(0.02, math.ceil(100 * max(size_spread, low_spread)) / 100)
    return {"rotation_deg": float(max(2, math.ceil(base_line_error_deg["p99"]))),
            "translate_frac": round(max(0.01, math.ceil(100 * shift) / 100), 2),
            "scale": [round(1 - spread, 2), round(1 + spread, 2)]}


LEVEL = "level"  # the level single-module grid (data/capture): its sample ids carry no capture prefix


def capture_of(sample_id: str) -> str:
    """The capture a sample came from: the id's prefix before '/' (a capture subdirectory, e.g. pitch_+10
    of data/capture_tilted, context_pitch_-15 of data/capture_context), `level` without one."""
    return sample_id.split("/", 1)[0] if "/" in sample_id else LEVEL


def select_captures(base: MaskSet, patterns: list[str]) -> MaskSet:
    """The pairs of `base` from the captures matching any of `patterns` (`level`, or shell patterns over
    the capture prefix such as `pitch_*`); the meta records the patterns."""
    if not patterns:
        raise ValueError("captures: name at least one capture (level, pitch_*, context_pitch_*)")
    captures = [capture_of(i) for i in base.ids]
    keep = np.array([any(fnmatch.fnmatchcase(c, p) for p in patterns) for c in captures], bool)
    if not keep.any():
        raise ValueError(f"captures {patterns}: no pair matches (the set holds {sorted(set(captures))})")
    ids = [i for i, k in zip(base.ids, keep, strict=True) if k]
    return MaskSet(base.masks[keep], base.volts[keep], base.base[keep], ids, {**base.meta, "captures": list(patterns)})


def augment(base: MaskSet, factor: int, rotation_deg: float, translate_frac: float, scale: list[float] | None,
            seed: int) -> MaskSet:
    """`factor` copies of every pair (copy 0 unchanged); factor 1 is the no-augmentation set."""
    if factor < 1:
        raise ValueError(f"augment.factor must be >= 1, got {factor}")
    transform = A.Compose([A.Affine(rotate=(-rotation_deg, rotation_deg),
                                    translate_percent=(-translate_frac, translate_frac),
                                    scale=tuple(scale) if scale else 1.0, interpolation=cv2.INTER_NEAREST,
                                    mask_interpolation=cv2.INTER_NEAREST, border_mode=cv2.BORDER_CONSTANT,
                                    fill=0, fill_mask=0, p=1.0)], seed=seed)
    n, size = len(base), base.size
    masks = np.zeros((n * factor, base.masks.shape[1], size, size), bool)
    for i in tqdm(range(n), desc=f"augment x{factor}", unit="pair", disable=factor == 1):
        src = base.masks[i]
        masks[i * factor] = src
        hwc = np.ascontiguousarray(src.transpose(1, 2, 0).astype(np.uint8))
        for k in range(1, factor):
            masks[i * factor + k] = transform(image=hwc)["image"].transpose(2, 0, 1) > 0
    meta = {**base.meta, "augmentation": {"factor": factor, "rotation_deg": rotation_deg,
                                          "translate_frac": translate_frac, "scale": scale, "seed": seed}}
    ids = [f"{sid}#{k}" for sid in base.ids for k in range(factor)]
    return MaskSet(masks, np.repeat(base.volts, factor, axis=0), np.repeat(base.base, factor), ids, meta)
