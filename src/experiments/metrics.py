"""Per-step metrics and their aggregation.

Image metric (the paper's): MSE between the target and current RGB images (0..255 scale, mean over
pixels and channels); normalized MSE = MSE_t / MSE_0. Its noise floor is the MSE between two captures
of one pose. On the sim also the true shape error (mean distance between corresponding backbone
points, and the tip distance, in mm) and per-module silhouette IoU against the target's label map.
"""

from __future__ import annotations

import math

import numpy as np

from src.core import labels as L
from src.perception.extractor import background_color


def image_mse(a: np.ndarray, b: np.ndarray) -> float:
    if a.shape != b.shape:
        raise ValueError(f"image MSE: target is {a.shape}, current image is {b.shape}")
    d = a.astype(np.float32) - b.astype(np.float32)
    return float(np.mean(d * d))


def robot_silhouette(image: np.ndarray, labels: np.ndarray | None = None, threshold: float = 40.0) -> np.ndarray:
    """Robot pixels: from the label map when there is one, else whatever differs from the background colour."""
    if labels is not None:
        return ((labels >= 1) & (labels < L.PLATE + L.MAX_MODULES)) | (labels == L.PAYLOAD)
    diff = np.abs(image.astype(np.float32) - background_color(image).astype(np.float32)).max(-1)
    return diff > threshold


def module_ious(target_labels: np.ndarray, labels: np.ndarray, n_modules: int) -> list[float]:
    """Silhouette IoU of each module (its three muscles) against the target's, module 1 = top."""
    out = []
    for m in range(n_modules):
        a, b = L.module_mask(target_labels, m), L.module_mask(labels, m)
        union = np.logical_or(a, b).sum()
        out.append(float(np.logical_and(a, b).sum() / union) if union else 1.0)
    return out


def shape_errors_mm(target_backbone: np.ndarray, backbone: np.ndarray) -> tuple[float, float]:
    """(mean backbone point distance, tip distance) in mm; the base point is excluded (it never moves)."""
    if target_backbone.shape != backbone.shape:
        raise ValueError(f"backbones differ in shape: {target_backbone.shape} vs {backbone.shape}")
    d = np.linalg.norm(target_backbone[1:] - backbone[1:], axis=1)
    return float(d.mean()), float(d[-1])


def plane_and_depth(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The image-plane and depth lengths of displacements `d` (..., 3): the front camera looks along world +y."""
    d = np.asarray(d, float)
    return np.hypot(d[..., 0], d[..., 2]), np.abs(d[..., 1])


def tip_error_split_mm(target_backbone: np.ndarray, backbone: np.ndarray) -> tuple[float, float]:
    """(image-plane, depth) parts of the tip error in mm."""
    plane, depth = plane_and_depth(np.asarray(backbone[-1], float) - np.asarray(target_backbone[-1], float))
    return float(plane), float(depth)


def module_end_errors_split_mm(target_backbone: np.ndarray, backbone: np.ndarray,
                               n_modules: int) -> tuple[list[float], list[float]]:
    """(image-plane, depth) error in mm of each module's end point, top module first. A module's end error is
    what the modules above it left plus its own: where the depth error starts down the chain shows which module
    the front view misleads. The backbone has `segments` points per module after the base point."""
    t, b = np.asarray(target_backbone, float), np.asarray(backbone, float)
    if t.shape != b.shape or (len(b) - 1) % n_modules:
        raise ValueError(f"backbones of shape {t.shape} and {b.shape} do not split into {n_modules} modules")
    per_module = (len(b) - 1) // n_modules
    plane, depth = plane_and_depth(b[per_module::per_module] - t[per_module::per_module])
    return plane.round(2).tolist(), depth.round(2).tolist()


def module_volt_errors(final_volts: str, target_volts: str) -> list[float] | None:
    """Mean |v − v_target| per module (chain position) from a run summary's ';'-joined voltage strings."""
    if not final_volts or not target_volts:
        return None
    v = np.array([float(x) for x in final_volts.split(";")]).reshape(-1, 3)
    t = np.array([float(x) for x in target_volts.split(";")]).reshape(-1, 3)
    if v.shape != t.shape:
        return None
    return np.abs(v - t).mean(1).round(3).tolist()


def steps_to_fraction(curve: list[float] | np.ndarray, fraction: float = 0.9) -> int | None:
    """First step whose reduction from step 0 reaches `fraction` of the final reduction (None: no reduction)."""
    c = np.asarray(curve, float)
    if len(c) < 2 or not np.isfinite(c).all():
        return None
    final = c[0] - c[-1]
    if final <= 0:
        return None
    return int(np.argmax(c[0] - c >= fraction * final - 1e-12))


def mean_std(values: list[float | None]) -> tuple[float | None, float | None]:
    """Mean and sample standard deviation (ddof = 1; 0 for one value) of the values that exist."""
    v = np.array([x for x in values if x is not None and math.isfinite(x)], float)
    if len(v) == 0:
        return None, None
    return float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else 0.0


RANDOM = "random"  # the name stem of a seeded random target (random_00, random_01, ...; plan.random_targets)


def is_random(posture: str) -> bool:
    return posture.startswith(f"{RANDOM}_")


BOOTSTRAP_RESAMPLES = 2000
BOOTSTRAP_SEED = 0  # fixed: the same runs give the same interval
NOISE = "within noise"


def bootstrap_ci(values: list[float] | np.ndarray, level: float = 0.95) -> list[float] | None:
    """Percentile-bootstrap interval of the mean of `values` (one per target); None without values."""
    v = np.array([x for x in values if x is not None and math.isfinite(x)], float)
    if len(v) == 0:
        return None
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    means = v[rng.integers(0, len(v), (BOOTSTRAP_RESAMPLES, len(v)))].mean(1)
    tail = 100 * (1 - level) / 2
    return [round(float(np.percentile(means, tail)), 4), round(float(np.percentile(means, 100 - tail)), 4)]


def per_target(runs: list[dict], key: str) -> dict[str, float]:
    """Posture → the mean of `key` over its finished runs (trials): the unit an interval resamples."""
    groups: dict[str, list[float]] = {}
    for r in runs:
        if r["status"] == "finished" and r.get(key) is not None and math.isfinite(r[key]):
            groups.setdefault(r.get("posture", r.get("run")), []).append(float(r[key]))
    return {posture: float(np.mean(v)) for posture, v in groups.items()}


def paired_targets(runs_a: list[dict], runs_b: list[dict], key: str = "final_nmse") -> list[tuple[float, float]]:
    """(a, b) per target both finished, trials averaged: a run that fails (a module miscount) takes its target out
    of both sides, so a comparison never credits whichever series failed on a hard target."""
    a, b = per_target(runs_a, key), per_target(runs_b, key)
    return [(a[t], b[t]) for t in sorted(set(a) & set(b))]


def paired_means(runs_a: list[dict], runs_b: list[dict], key: str = "final_nmse") -> tuple[float, float, int] | None:
    """Mean `key` of `a` and of `b` over the targets both finished, and how many; None without one."""
    pairs = paired_targets(runs_a, runs_b, key)
    if not pairs:
        return None
    a, b = np.array(pairs).T
    return float(a.mean()), float(b.mean()), len(pairs)


def paired_difference(runs_a: list[dict], runs_b: list[dict], key: str = "final_nmse",
                      scale_b: float = 1.0) -> dict | None:
    """Mean over the targets both finished of `a − scale_b · b`, with its bootstrap interval and the target count."""
    d = [a - scale_b * b for a, b in paired_targets(runs_a, runs_b, key)]
    if not d:
        return None
    return {"mean": round(float(np.mean(d)), 4), "ci95": bootstrap_ci(d), "targets": len(d)}


def interval_verdict(ci: list[float] | None, line: float, below: bool = True) -> str | None:
    """"met" when the whole interval lies on the good side of `line` (below it, or above when `below` is False),
    "missed" when it lies wholly on the other side, "within noise" when it straddles; None without an interval."""
    if ci is None:
        return None
    low, high = (ci[0], ci[1]) if below else (-ci[1], -ci[0])
    line = line if below else -line
    return "met" if high <= line else "missed" if low > line else NOISE


def combined_verdict(words: list[str | None]) -> str | None:
    """One verdict for criteria that must all hold: missed if any is, else within noise if any is, else None if
    any is unmeasured (or there are none), else met."""
    for word in ("missed", NOISE):
        if word in words:
            return word
    return None if not words or None in words else "met"


def _r(x: float | None, nd: int = 4) -> float | None:
    return None if x is None else round(x, nd)


def _mean_lists(rows: list[list[float] | None]) -> list[float] | None:
    rows = [r for r in rows if r is not None]
    return np.mean(np.array(rows, float), 0).round(3).tolist() if rows else None


def aggregate(runs: list[dict]) -> dict:
    """`results[series][N]` from finished run summaries (series: variant, or variant:condition)."""
    results: dict[str, dict[str, dict]] = {}
    groups: dict[tuple[str, int], list[dict]] = {}
    for r in runs:
        if r["status"] == "finished":
            groups.setdefault((r["series"], r["n_modules"]), []).append(r)
    for (series, n), rs in sorted(groups.items()):
        curves = np.array([r["nmse_curve"] for r in rs], float)
        mean_curve = curves.mean(0)
        nmse_m, nmse_s = mean_std([r["final_nmse"] for r in rs])
        tip_m, tip_s = mean_std([r["final_tip_error_mm"] for r in rs])
        results.setdefault(series, {})[str(n)] = {
            "final_nmse_mean": _r(nmse_m), "final_nmse_std": _r(nmse_s),
            "final_nmse_ci95": bootstrap_ci(list(per_target(rs, "final_nmse").values())),
            "final_tip_error_mm_ci95": bootstrap_ci(list(per_target(rs, "final_tip_error_mm").values())),
            "targets": len({r.get("posture", r.get("run")) for r in rs}),
            "final_tip_error_mm_mean": _r(tip_m, 2), "final_tip_error_mm_std": _r(tip_s, 2),
            "final_backbone_error_mm_mean": _r(mean_std([r["final_backbone_error_mm"] for r in rs])[0], 2),
            "final_iou_mean": _r(mean_std([r["final_iou_mean"] for r in rs])[0]),
            "final_tip_error_plane_mm_mean": _r(mean_std([r.get("final_tip_error_plane_mm") for r in rs])[0], 2),
            "final_tip_error_depth_mm_mean": _r(mean_std([r.get("final_tip_error_depth_mm") for r in rs])[0], 2),
            "final_volt_error_by_module": _mean_lists([module_volt_errors(r.get("final_volts", ""),
                                                                          r.get("target_volts", "")) for r in rs]),
            "final_end_error_plane_mm_by_module": _mean_lists([r.get("final_end_error_plane_mm") for r in rs]),
            "final_end_error_depth_mm_by_module": _mean_lists([r.get("final_end_error_depth_mm") for r in rs]),
            "steps_to_90pct": steps_to_fraction(mean_curve, 0.9),  # on the mean curve, as plotted
            "noise_floor_nmse_mean": _r(mean_std([r["noise_floor_nmse"] for r in rs])[0]),
            "condition_floor_nmse_mean": _r(mean_std([r.get("condition_floor_nmse") for r in rs])[0]),
            "scene_change_nmse_mean": _r(mean_std([r.get("scene_change_nmse") for r in rs])[0]),
            "initial_mse_mean": _r(mean_std([r["initial_mse"] for r in rs])[0], 2),
            "runs": len(rs),
        }
    return results


def mean_curves(runs: list[dict]) -> dict[tuple[str, int], dict]:
    """Per (series, N): step-wise mean and std of the normalized MSE over finished runs."""
    groups: dict[tuple[str, int], list[list[float]]] = {}
    for r in runs:
        if r["status"] == "finished":
            groups.setdefault((r["series"], r["n_modules"]), []).append(r["nmse_curve"])
    out = {}
    for key, curves in sorted(groups.items()):
        c = np.array(curves, float)
        out[key] = {"mean": c.mean(0), "std": c.std(0, ddof=1) if len(c) > 1 else np.zeros(c.shape[1]),
                    "runs": len(c)}
    return out
