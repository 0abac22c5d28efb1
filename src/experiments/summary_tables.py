"""The report's number formats and the markdown tables every experiment section shares."""

from __future__ import annotations

import math

import numpy as np

from src.experiments.summary_data import PAPER, result


def fmt(x: float | None, nd: int = 2) -> str:
    """A number, or "–" when there is none (or it is not finite)."""
    return "–" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{nd}f}"


def pm(r: dict | None, key: str = "final_nmse", nd: int = 2) -> str:
    """"mean ± std" of `key` in one result, "–" when it has none."""
    if r is None or r.get(f"{key}_mean") is None:
        return "–"
    return f"{r[f'{key}_mean']:.{nd}f} ± {r[f'{key}_std']:.{nd}f}"


def verdict(ok: bool | None) -> str:
    return "not measured" if ok is None else ("**met**" if ok else "**not met**")


def n_note(n: int | None, exp: dict | None = None, series: str = PAPER) -> str:
    """Says when a "5-module" row shows another N, and how many runs at that N failed."""
    notes = [] if n in (None, 5) else [f"N={n}: no 5-module runs"]
    if exp is not None and n is not None:
        failed = sum(r["status"] != "finished" for r in exp["runs"] if r["series"] == series and r["n_modules"] == n)
        if failed:
            notes.append(f"{failed} more failed")
    return f" ({'; '.join(notes)})" if notes else ""


def perception_phrase(metrics: list[dict]) -> str:
    """The perception of every variant in one phrase, from each experiment's metrics: `perception` is {variant: mode},
    or one mode for all its `variants` when `perception=` is set for the whole run."""
    by_mode: dict[str, set[str]] = {}
    for m in metrics:
        modes = m["perception"] if isinstance(m["perception"], dict) else dict.fromkeys(m["variants"], m["perception"])
        for variant, mode in modes.items():
            by_mode.setdefault(str(mode), set()).add(variant)
    if len(by_mode) == 1:
        return f"{next(iter(by_mode))} for every variant"
    return "; ".join(f"{mode} for {', '.join(f'`{v}`' for v in sorted(vs))}" for mode, vs in sorted(by_mode.items()))


def per_n_table(exp: dict, series: list[str], condition_floor: bool = False, scene_change: bool = False) -> list[str]:
    """`condition_floor`: a column with the image metric's floor under each condition (the payload's: the target's
    own voltages under the load; a scene's floor is the noise floor, already a column). `scene_change`: one with
    what a scene-only condition alone adds to the image metric against the nominal target (the runs are scored
    against the target captured under the condition)."""
    ns = sorted({int(n) for s in series for n in exp["metrics"]["results"].get(s, {})})
    extra = (" condition floor (NMSE) |" if condition_floor else "") + (
        " scene alone, against the nominal target (NMSE) |" if scene_change else "")
    lines = ["| series | N | runs | final NMSE (mean ± std) | steps to 90 % | noise floor (NMSE) |" + extra +
             " tip error mm | backbone error mm | silhouette IoU |", "|---|---|---|---|---|---|---|---|---|"
             + "---|" * (condition_floor + scene_change)]
    for s in series:
        for n in ns:
            r = result(exp, s, n)
            if r is None:
                continue
            to90 = "–" if r["steps_to_90pct"] is None else r["steps_to_90pct"]
            floor = f" {fmt(r.get('condition_floor_nmse_mean'), 3)} |" if condition_floor else ""
            floor += f" {fmt(r.get('scene_change_nmse_mean'), 3)} |" if scene_change else ""
            lines.append(f"| {s} | {n} | {r['runs']} | {pm(r)} | {to90} | "
                         f"{fmt(r['noise_floor_nmse_mean'], 3)} |{floor} {pm(r, 'final_tip_error_mm', 1)} | "
                         f"{fmt(r['final_backbone_error_mm_mean'], 1)} | {fmt(r['final_iou_mean'], 3)} |")
    return lines


def breakdown_table(exp: dict, series: list[str]) -> list[str]:
    """Per-module voltage error (by chain position, top first) and the tip error split by view axis."""
    lines = ["| series | N | mean abs(v − v_target) per module, V (top → tip) | tip error mm: image plane | depth |",
             "|---|---|---|---|---|"]
    for s in series:
        for n in sorted(int(k) for k in exp["metrics"]["results"].get(s, {})):
            r = result(exp, s, n)
            per = r.get("final_volt_error_by_module")
            lines.append(f"| {s} | {n} | {' · '.join(f'{v:.2f}' for v in per) if per else '–'} | "
                         f"{fmt(r.get('final_tip_error_plane_mm_mean'), 1)} | "
                         f"{fmt(r.get('final_tip_error_depth_mm_mean'), 1)} |")
    return lines


def posture_table(runs: list[dict], series: list[str], postures: list[str] | None = None) -> list[str]:
    """Final normalized MSE per (series, N, target posture), nominal runs, trials averaged: one posture that
    bends in depth can hold a mean up. A posture whose runs all failed reads "failed", one not run "–".
    Columns in the order of `postures` (the experiment's), else as the runs first name them."""
    nominal = [r for r in runs if r.get("condition", "nominal") == "nominal"]
    postures = postures or list(dict.fromkeys(r["posture"] for r in nominal))
    lines = ["| series | N | " + " | ".join(postures) + " |", "|---|---|" + "---|" * len(postures)]
    for s in series:
        cells: dict[tuple[int, str], list[float | None]] = {}
        for r in nominal:
            if r["series"] == s:
                ok = r.get("status") == "finished" and r.get("final_nmse") is not None
                cells.setdefault((int(r["n_modules"]), r["posture"]), []).append(r["final_nmse"] if ok else None)
        for n in sorted({n for n, _ in cells}):
            row = []
            for posture in postures:
                got = [v for v in cells.get((n, posture), []) if v is not None]
                row.append(f"{np.mean(got):.2f}" if got else ("failed" if (n, posture) in cells else "–"))
            lines.append(f"| {s} | {n} | " + " | ".join(row) + " |")
    return lines
