"""The report's number formats and the markdown tables every experiment section shares."""

from __future__ import annotations

import math

import numpy as np

from src.experiments.metrics import NOISE, interval_verdict, is_random, paired_difference
from src.experiments.summary_data import PAPER, result, series_runs


def fmt(x: float | None, nd: int = 2) -> str:
    """A number, or "–" when there is none (or it is not finite)."""
    return "–" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{nd}f}"


def pm(r: dict | None, key: str = "final_nmse", nd: int = 2) -> str:
    """"mean ± std" of `key` in one result, "–" when it has none."""
    if r is None or r.get(f"{key}_mean") is None:
        return "–"
    return f"{r[f'{key}_mean']:.{nd}f} ± {r[f'{key}_std']:.{nd}f}"


def verdict(ok: bool | None) -> str:
    """A verdict on a figure without an interval (a spread over trials of one target, a trend)."""
    return "not measured" if ok is None else ("**met**" if ok else "**missed**")


def interval_word(word: str | None) -> str:
    """A verdict by the interval rule (metrics.interval_verdict): met, missed, or within noise."""
    return "not measured" if word is None else word if word == NOISE else f"**{word}**"


def with_interval(r: dict | None, key: str = "final_nmse", nd: int = 2) -> str:
    """"mean [low, high]": the mean and its 95 % bootstrap interval over targets; "–" when there is none."""
    if r is None or r.get(f"{key}_mean") is None:
        return "–"
    ci = r.get(f"{key}_ci95")
    interval = "" if ci is None else f" [{ci[0]:.{nd}f}, {ci[1]:.{nd}f}]"
    return f"{r[f'{key}_mean']:.{nd}f}{interval}"


def difference_text(d: dict | None, nd: int = 3) -> str:
    """A paired difference: "+0.012 [−0.004, +0.030] (20 targets)"."""
    if d is None:
        return "–"
    lo, hi = d["ci95"]
    return f"{d['mean']:+.{nd}f} [{lo:+.{nd}f}, {hi:+.{nd}f}] ({d['targets']} targets)"


def margin(exp: dict | None, a: str, b: str, n: int, key: str = "final_nmse", scale_b: float = 1.0,
           exp_b: dict | None = None) -> dict | None:
    """`a − scale_b · b` at N = n, paired on the targets both finished (`b`'s runs from `exp_b` if given)."""
    return paired_difference(series_runs(exp, a, n), series_runs(exp if exp_b is None else exp_b, b, n), key, scale_b)


def margin_word(m: dict | None, above: bool = False) -> str:
    """The interval rule on a margin: met when it lies below zero (above zero with `above`)."""
    return interval_word(None if m is None else interval_verdict(m["ci95"], 0.0, below=not above))


def paired_table(exp: dict, pairs: list[tuple[str, str]]) -> list[str]:
    """Per N, the final normalized MSE of `a` minus that of `b` on the targets both finished (trials averaged),
    with its 95 % bootstrap interval: below zero, `a` ends closer to its targets."""
    ns = sorted({int(r["n_modules"]) for r in exp["runs"]})
    lines = ["| a − b | " + " | ".join(f"N = {n}" for n in ns) + " |", "|---|" + "---|" * len(ns)]
    for a, b in pairs:
        cells = [difference_text(margin(exp, a, b, n)) for n in ns]
        lines.append(f"| {a} − {b} | " + " | ".join(cells) + " |")
    return lines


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
    lines = ["| series | N | runs | final NMSE (mean ± std) | 95 % interval (targets) | steps to 90 % | "
             "noise floor (NMSE) |" + extra + " tip error mm | backbone error mm | silhouette IoU |",
             "|---|---|---|---|---|---|---|---|---|---|" + "---|" * (condition_floor + scene_change)]
    for s in series:
        for n in ns:
            r = result(exp, s, n)
            if r is None:
                continue
            to90 = "–" if r["steps_to_90pct"] is None else r["steps_to_90pct"]
            floor = f" {fmt(r.get('condition_floor_nmse_mean'), 3)} |" if condition_floor else ""
            floor += f" {fmt(r.get('scene_change_nmse_mean'), 3)} |" if scene_change else ""
            ci = r.get("final_nmse_ci95")
            interval = "–" if ci is None else f"[{ci[0]:.2f}, {ci[1]:.2f}] ({r.get('targets')})"
            lines.append(f"| {s} | {n} | {r['runs']} | {pm(r)} | {interval} | {to90} | "
                         f"{fmt(r['noise_floor_nmse_mean'], 3)} |{floor} {pm(r, 'final_tip_error_mm', 1)} | "
                         f"{fmt(r['final_backbone_error_mm_mean'], 1)} | {fmt(r['final_iou_mean'], 3)} |")
    return lines


def breakdown_table(exp: dict, series: list[str]) -> list[str]:
    """Per module (by chain position, top first): the voltage error and its end point's error split by view axis,
    image plane / depth; then the tip's."""
    lines = ["| series | N | mean abs(v − v_target) per module, V (top → tip) | module end error mm, image plane / "
             "depth (top → tip) | tip error mm: image plane | depth |", "|---|---|---|---|---|---|"]
    for s in series:
        for n in sorted(int(k) for k in exp["metrics"]["results"].get(s, {})):
            r = result(exp, s, n)
            per = r.get("final_volt_error_by_module")
            plane, depth = r.get("final_end_error_plane_mm_by_module"), r.get("final_end_error_depth_mm_by_module")
            ends = "–" if not (plane and depth) else " · ".join(
                f"{p:.0f} / {d:.0f}" for p, d in zip(plane, depth, strict=True))
            lines.append(f"| {s} | {n} | {' · '.join(f'{v:.2f}' for v in per) if per else '–'} | {ends} | "
                         f"{fmt(r.get('final_tip_error_plane_mm_mean'), 1)} | "
                         f"{fmt(r.get('final_tip_error_depth_mm_mean'), 1)} |")
    return lines


def posture_table(runs: list[dict], series: list[str], postures: list[str] | None = None) -> list[str]:
    """Final normalized MSE per (series, N, target posture), nominal runs, trials averaged: one posture that
    bends in depth can hold a mean up. A posture whose runs all failed reads "failed", one not run "–".
    Columns in the order of `postures` (the experiment's), else as the runs first name them."""
    nominal = [r for r in runs if r.get("condition", "nominal") == "nominal"]
    postures = [p for p in postures or dict.fromkeys(r["posture"] for r in nominal) if not is_random(p)]
    randoms = sorted({r["posture"] for r in nominal if is_random(r["posture"])})
    extra = [f"random ({len(randoms)}, mean)"] if randoms else []
    lines = ["| series | N | " + " | ".join(postures + extra) + " |", "|---|---|" + "---|" * len(postures + extra)]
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
            if randoms:
                means = [np.mean(v) for v in (
                    [x for x in cells.get((n, p), []) if x is not None] for p in randoms) if v]
                row.append(f"{np.mean(means):.2f}" if means else "–")
            lines.append(f"| {s} | {n} | " + " | ".join(row) + " |")
    return lines
