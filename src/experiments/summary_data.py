"""What reports/summary.md reads, and the numbers its tables compare.

Each experiment's metrics.json and run summaries, the capture and training timings, a variant's
configured settings; then per-N finals and the same runs paired across two series.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import yaml

from src.experiments.metrics import paired_means

PAPER = "paper"  # the variant the paper's figures describe
NOAUG = "paper_noaug"
OURS = "ours"  # canonical frames + near pairs + delta
OURS_2VIEW = "ours_2view"  # ours + the side camera's silhouettes
IBVS = "ibvs_broyden"
MASK_WITH, MASK_WITHOUT = "with_reconstruction", "without_reconstruction"  # `paper` under mask loss
OURS_MASK_WITH, OURS_MASK_WITHOUT = "ours_with_reconstruction", "ours_without_reconstruction"
PERTURBATIONS = ("lighting", "obstacle", "affine")  # the scene-only conditions of `perturbation`
PAYLOAD_KG = 0.5  # conf/exp/payload.yaml's physics.payload_kg, for the labels


# --- reading -------------------------------------------------------------------------------------
def load_experiment(root: Path, name: str) -> dict | None:
    """metrics.json and the run summaries of one experiment, or None when it has not been run."""
    path = root / name / "metrics.json"
    if not path.is_file():
        return None
    runs = [json.loads(p.read_text()) for p in sorted((root / name / "runs").glob("*/summary.json"))]
    return {"name": name, "dir": root / name, "metrics": json.loads(path.read_text()), "runs": runs}


def _capture_minutes(summary: dict, name: str) -> str:
    """The capture time of one set; a resumed capture is extrapolated from the samples it took."""
    counts, seconds = summary.get(name, {}), float(summary[f"{name}_s"])
    planned, captured = counts.get("planned"), counts.get("captured")
    if planned is None or captured is None or captured == planned:
        return f"{seconds / 60:.1f} min"
    if captured == 0:
        return "reused from an earlier capture (not timed)"
    return f"≈{seconds / captured * planned / 60:.1f} min (extrapolated from {captured} new samples)"


def load_timings(capture_summary: Path | None, learning_dir: Path | None) -> dict:
    """{"capture": {set: text}, "training": {report: seconds}}, each only when its files exist."""
    out: dict = {}
    if capture_summary is not None and capture_summary.is_file():
        s = json.loads(capture_summary.read_text())
        out["capture"] = {name: _capture_minutes(s, name) for name in ("grid", "poses") if f"{name}_s" in s}
    if learning_dir is not None and learning_dir.is_dir():
        for p in sorted(learning_dir.glob("*.json")):
            data = json.loads(p.read_text())
            if isinstance(data, dict) and isinstance(data.get("train_s"), int | float):
                out.setdefault("training", {})[p.stem] = float(data["train_s"])
    return out


def gain_of(exp: dict | None, variant: str) -> float | None:
    """The gain K a variant ran with (metrics.json `gains`), None when unknown."""
    return None if exp is None else exp["metrics"].get("gains", {}).get(variant)


def variant_setting(exp: dict | None, variant: str, key: str) -> object | None:
    """A variant's configured value (the experiment's config.yaml, `exp.variants`), None when unknown."""
    path = None if exp is None else exp["dir"] / "config.yaml"
    if path is None or not path.is_file():
        return None
    return ((yaml.safe_load(path.read_text()) or {}).get("exp", {}).get("variants", {}).get(variant) or {}).get(key)


# --- looking up ----------------------------------------------------------------------------------
def result(exp: dict | None, series: str, n: int) -> dict | None:
    """The aggregated results of one series at N = n."""
    if exp is None:
        return None
    return exp["metrics"]["results"].get(series, {}).get(str(n))


def top(exp: dict | None, series: str) -> tuple[int | None, dict | None]:
    """(largest N, its results) of a series: the paper's 5-module figures, or the largest N run."""
    if exp is None or not exp["metrics"]["results"].get(series):
        return None, None
    n = max(int(k) for k in exp["metrics"]["results"][series])
    return n, result(exp, series, n)


def finals_by_n(exp: dict | None, series: str) -> dict[int, float]:
    """Mean final normalized MSE per N, the N without one left out."""
    if exp is None:
        return {}
    return {int(n): r["final_nmse_mean"] for n, r in exp["metrics"]["results"].get(series, {}).items()
            if r["final_nmse_mean"] is not None}


def final_bars(exp: dict, series: dict[str, str]) -> dict[str, dict[int, tuple[float, float]]]:
    """{label: {N: (mean, std) of the final normalized MSE}} for `series` = {series: label}."""
    return {label: {int(n): (r["final_nmse_mean"], r["final_nmse_std"])
                    for n, r in exp["metrics"]["results"].get(s, {}).items() if r["final_nmse_mean"] is not None}
            for s, label in series.items()}


def grows(values: dict[int, float]) -> bool | None:
    """Whether values rise with N (least-squares slope > 0)."""
    if len(values) < 2:
        return None
    ns = np.array(sorted(values), float)
    return bool(np.polyfit(ns, [values[int(n)] for n in ns], 1)[0] > 0)


# --- pairing -------------------------------------------------------------------------------------
def series_runs(exp: dict | None, series: str, n: int) -> list[dict]:
    """The runs of one series at N = n (a series names its condition unless nominal: `ours`, `ours:payload`)."""
    return [] if exp is None else [r for r in exp["runs"] if r["series"] == series and int(r["n_modules"]) == n]


def paired_finals(exp: dict | None, a: str, b: str, key: str = "final_nmse",
                  exp_b: dict | None = None) -> dict[int, tuple[float, float, int]]:
    """Per N: mean final `key` of series `a` and of `b` over the targets both finished, and how many
    (`metrics.paired_targets`). `exp_b`: `b`'s runs come from that experiment (same targets, e.g. mask loss
    against structural)."""
    if exp is None:
        return {}
    other = exp if exp_b is None else exp_b
    out = {}
    for n in sorted({int(r["n_modules"]) for r in exp["runs"] if r["series"] == a}):
        pair = paired_means(series_runs(exp, a, n), series_runs(other, b, n), key)
        if pair is not None:
            out[n] = pair
    return out


def paired_tip_errors(exp: dict | None, a: str, b: str, n: int,
                      exp_b: dict | None = None) -> tuple[float, float, int] | None:
    """Mean final tip error (mm) of series `a` and of `b` (in `exp_b` if given) at N = n over the targets both
    finished."""
    return paired_finals(exp, a, b, "final_tip_error_mm", exp_b=exp_b).get(n)
