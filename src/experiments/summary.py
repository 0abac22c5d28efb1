"""reports/summary.md: every experiment beside the paper's figures (SPEC §5), met or not, with plots.

Reads what the evaluate stages wrote (reports/experiments/<exp>/metrics.json and runs/*/summary.json)
and, when present, the capture summary and training reports for the timing rows. Each verdict states
its criterion; "not run" and "no finished runs" are said as such.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import yaml

from src.data.atomic import read_png, write_text
from src.experiments import metrics as M
from src.experiments import plots

PAPER = "paper"  # the variant the paper's figures describe
NOAUG = "paper_noaug"
OURS = "ours"  # canonical frames + near pairs + delta
OURS_2VIEW = "ours_2view"  # ours + the side camera's silhouettes
TOL = 0.1  # absolute normalized-MSE tolerance used by "comparable" and "≈"
PAPER_N5_NMSE = 0.4  # the paper's 5-module final error (Fig. 5b)
PAPER_REPEAT_NMSE = 0.33  # its 5-module twisted target over 5 trials (Fig. 6)


# --- loading -------------------------------------------------------------------------------------
def load_experiment(root: Path, name: str) -> dict | None:
    """metrics.json and the run summaries of one experiment, or None when it has not been run."""
    path = root / name / "metrics.json"
    if not path.is_file():
        return None
    runs = [json.loads(p.read_text()) for p in sorted((root / name / "runs").glob("*/summary.json"))]
    return {"name": name, "dir": root / name, "metrics": json.loads(path.read_text()), "runs": runs}


def result(exp: dict | None, series: str, n: int) -> dict | None:
    if exp is None:
        return None
    return exp["metrics"]["results"].get(series, {}).get(str(n))


def fmt(x: float | None, nd: int = 2) -> str:
    return "–" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{nd}f}"


def pm(r: dict | None, key: str = "final_nmse", nd: int = 2) -> str:
    if r is None or r.get(f"{key}_mean") is None:
        return "–"
    return f"{r[f'{key}_mean']:.{nd}f} ± {r[f'{key}_std']:.{nd}f}"


def verdict(ok: bool | None) -> str:
    return "not measured" if ok is None else ("**met**" if ok else "**not met**")


# --- figures -------------------------------------------------------------------------------------
def curves_for(exp: dict, keep) -> dict[str, dict]:
    """Mean ± std curves of the finished runs whose (series, N) `keep` accepts, labelled."""
    out = {}
    for (series, n), c in M.mean_curves(exp["runs"]).items():
        label = keep(series, n)
        if label:
            out[label] = c
    return out


def _crop_box(images: list[np.ndarray], pad: int = 12) -> tuple[int, int, int, int]:
    """The box around every non-white pixel of `images` (they share one size)."""
    ink = np.zeros(images[0].shape[:2], bool)
    for img in images:
        ink |= img.min(-1) < 250
    ys, xs = np.nonzero(ink)
    if len(ys) == 0:
        return 0, 0, images[0].shape[0], images[0].shape[1]
    h, w = ink.shape
    return max(ys.min() - pad, 0), max(xs.min() - pad, 0), min(ys.max() + pad, h), min(xs.max() + pad, w)


def overlay_figure(path: Path, exp: dict, rows: list[tuple[str, object]], which: str = "final") -> Path | None:
    """A grid of overlays: one row per (label, predicate on a run summary), one column per posture."""
    present = {r["posture"] for r in exp["runs"]}
    postures = [p for p in exp["metrics"].get("postures", []) if p in present] or sorted(present)
    cells, labels, notes = [], [], []
    for label, pred in rows:
        row, why = [], []
        for posture in postures:
            run = next((r for r in exp["runs"] if pred(r) and r["posture"] == posture), None)
            png = exp["dir"] / "runs" / run["run"] / f"overlay_{which}.png" if run else None
            row.append(read_png(png) if png is not None and png.is_file() else None)
            why.append("" if run is None or run["status"] == "finished" else
                       ("target miscounted" if run["error"].startswith("target") else
                        f"{run['status']} at step {run['steps_done']}"))
        if any(img is not None for img in row) or any(why):
            present = [img for img in row if img is not None]
            y0, x0, y1, x1 = _crop_box(present) if present else (0, 0, 1, 1)
            cells.append([None if img is None else img[y0:y1, x0:x1] for img in row])
            labels.append(label)
            notes.append(why)
    if not cells:
        return None
    return plots.overlay_grid(path, cells, labels, postures, f"{exp['metrics']['title']}: {which} step "
                                                            f"(target red, actual blue)", notes)


def figure_link(path: Path | None, md_dir: Path, alt: str) -> str:
    if path is None:
        return f"*({alt}: no finished runs)*"
    return f"![{alt}]({path.relative_to(md_dir).as_posix() if path.is_relative_to(md_dir) else path})"


# --- the document --------------------------------------------------------------------------------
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


def _grows(values: dict[int, float]) -> bool | None:
    """Whether values rise with N (least-squares slope > 0)."""
    if len(values) < 2:
        return None
    ns = np.array(sorted(values), float)
    return bool(np.polyfit(ns, [values[int(n)] for n in ns], 1)[0] > 0)


def finals_by_n(exp: dict | None, series: str) -> dict[int, float]:
    if exp is None:
        return {}
    return {int(n): r["final_nmse_mean"] for n, r in exp["metrics"]["results"].get(series, {}).items()
            if r["final_nmse_mean"] is not None}


def paired_finals(exp: dict | None, a: str, b: str, key: str = "final_nmse", nominal_only: bool = True,
                  exp_b: dict | None = None) -> dict[int, tuple[float, float, int]]:
    """Per N: mean final `key` of `a` and of `b` over the (posture, trial) runs that both finished, and how many.

    A run that fails (a module miscount) drops out of its own series' mean only; comparing the two means
    over different postures would credit whichever series failed on a hard posture. `nominal_only`: runs
    of the nominal condition only (a perturbed series, `ours:affine`, set `False`). `exp_b`: `b`'s runs come
    from that experiment (same postures and targets, e.g. mask loss against structural).
    """
    if exp is None:
        return {}

    def finals(e: dict, series: str) -> dict[int, dict[tuple[str, int], float]]:
        out: dict[int, dict[tuple[str, int], float]] = {}
        for r in e["runs"]:
            if r["series"] == series and r.get("status") == "finished" and r.get(key) is not None \
                    and (not nominal_only or r.get("condition") == "nominal"):
                out.setdefault(int(r["n_modules"]), {})[(r["posture"], int(r["trial"]))] = r[key]
        return out

    runs_a, runs_b = finals(exp, a), finals(exp if exp_b is None else exp_b, b)
    out = {}
    for n in sorted(runs_a):
        common = sorted(set(runs_a[n]) & set(runs_b.get(n, {})))
        if common:
            out[n] = (float(np.mean([runs_a[n][k] for k in common])), float(np.mean([runs_b[n][k] for k in common])),
                      len(common))
    return out


def paired_tip_errors(exp: dict | None, a: str, b: str, n: int,
                      exp_b: dict | None = None) -> tuple[float, float, int] | None:
    """Mean final tip error (mm) of series `a` and of `b` (in `exp_b` if given) at N = n over the (posture,
    trial) runs both finished."""
    return paired_finals(exp, a, b, "final_tip_error_mm", nominal_only=False, exp_b=exp_b).get(n)


def top(exp: dict | None, series: str) -> tuple[int | None, dict | None]:
    """(largest N, its results) of a series: the paper's 5-module figures, or the largest N run."""
    if exp is None or not exp["metrics"]["results"].get(series):
        return None, None
    n = max(int(k) for k in exp["metrics"]["results"][series])
    return n, result(exp, series, n)


def _n_note(n: int | None, exp: dict | None = None, series: str = PAPER) -> str:
    notes = [] if n in (None, 5) else [f"N={n}: no 5-module runs"]
    if exp is not None and n is not None:
        failed = sum(r["status"] != "finished" for r in exp["runs"] if r["series"] == series and r["n_modules"] == n)
        if failed:
            notes.append(f"{failed} more failed")
    return f" ({'; '.join(notes)})" if notes else ""


def paper_rows(exps: dict[str, dict | None], timings: dict) -> list[str]:
    """SPEC §5, row by row: the paper's figure, ours, the criterion and whether it is met."""
    st, rep, abl, pert, pay, ml = (exps.get(k) for k in ("structural", "repeatability", "ablation", "perturbation",
                                                         "payload", "mask_loss"))
    rows = ["| what | paper | this rig, `paper` variant | criterion | verdict |", "|---|---|---|---|---|"]
    # 5-module final error
    n5, r5 = top(st, PAPER)
    line = round(PAPER_N5_NMSE + TOL, 3)  # one number for the test and the text
    ok = None if r5 is None else r5["final_nmse_mean"] <= line
    rows.append(f"| 5-module final error | NMSE ≈ {PAPER_N5_NMSE:g} | {pm(r5)} over {r5['runs'] if r5 else 0} postures"
                f"{_n_note(n5, st)} | mean ≤ {line:g} | {verdict(ok)} |")
    # repeatability
    nr, rr = top(rep, PAPER)
    line, spread = round(PAPER_REPEAT_NMSE + TOL, 3), 0.05
    ok = None if rr is None else (rr["final_nmse_mean"] <= line and rr["final_nmse_std"] <= spread)
    rows.append(f"| 5-module twisted, 5 trials | {PAPER_REPEAT_NMSE:g} ± 0.01 | {pm(rr, nd=3)} over "
                f"{rr['runs'] if rr else 0} runs{_n_note(nr, rep)} | mean ≤ {line:g} and std ≤ {spread:g} | "
                f"{verdict(ok)} |")
    # convergence
    steps = {int(n): r["steps_to_90pct"] for n, r in (st["metrics"]["results"].get(PAPER, {}) if st else {}).items()}
    known = [s for s in steps.values() if s is not None]
    ok = None if not steps else (len(known) == len(steps) and max(known) <= 5)
    listed = ", ".join(f"N={n}: {'no reduction' if s is None else s}" for n, s in sorted(steps.items())) or "–"
    rows.append(f"| convergence | ≈ 4 steps (20 s at 0.2 Hz) | steps to 90 % of the final reduction: {listed} | "
                f"≤ 5 steps for every N | {verdict(ok)} |")
    # ablation
    aug, noaug = finals_by_n(abl, PAPER), finals_by_n(abl, NOAUG)
    grows, common = _grows(noaug), sorted(set(aug) & set(noaug))
    chains = [n for n in common if n >= 2]
    helps = None if not chains else float(np.mean([noaug[n] - aug[n] for n in chains])) > 0
    ok = None if grows is None or helps is None else (grows and helps)
    ours = ", ".join(f"N={n}: {fmt(aug[n])} vs {fmt(noaug[n])}" for n in common) or "–"
    rows.append(f"| augmentation ablation | without augmentation the error grows with N | with vs without: {ours} | "
                f"no-aug error rises with N (slope > 0) and exceeds aug on average for N ≥ 2 | {verdict(ok)} |")
    # perturbations
    n_p, nominal = top(pert, PAPER)
    for cond in ("lighting", "obstacle", "affine"):
        rc = result(pert, f"{PAPER}:{cond}", n_p) if n_p else None
        ok = None if rc is None or nominal is None else rc["final_nmse_mean"] <= nominal["final_nmse_mean"] + TOL
        note = _n_note(n_p, pert, f"{PAPER}:{cond}")
        rows.append(f"| perturbation: {cond} (5 modules) | converges to a level comparable to normal | "
                    f"{pm(rc)} vs nominal {pm(nominal)}{note} | within +{TOL} of nominal | {verdict(ok)} |")
    # payload
    n_w, p0 = top(pay, PAPER)
    p1 = result(pay, f"{PAPER}:payload", n_w) if n_w else None
    ok = None if p0 is None or p1 is None else (abs(p1["final_nmse_mean"] - p0["final_nmse_mean"]) <= TOL
                                                and p1["final_nmse_std"] > p0["final_nmse_std"])
    note = _n_note(n_w, pay, f"{PAPER}:payload")
    rows.append(f"| payload 500 g | mean final error comparable, larger spread across postures | "
                f"{pm(p1)} vs {pm(p0)} without{note} | means within {TOL}, std larger | {verdict(ok)} |")
    # mask loss
    without, with_ = finals_by_n(ml, "without_reconstruction"), finals_by_n(ml, "with_reconstruction")
    common = sorted(set(without) & set(with_))
    ok = None
    if common:
        still = float(np.mean([without[n] for n in common]))
        better = float(np.mean([without[n] - with_[n] for n in common]))
        ok = still >= 0.8 and better >= 0.05
    ours = ", ".join(f"N={n}: {fmt(without[n])} → {fmt(with_[n])}" for n in common) or "–"
    rows.append(f"| mask loss | without reconstruction the robot hardly moves; with it the error decreases | "
                f"final NMSE without → with: {ours} | without ≥ 0.8 on average, with at least 0.05 below it | "
                f"{verdict(ok)} |")
    # the baseline (no paper figure): who ends lower, per N
    base = exps.get("baseline")
    ours_b, ibvs = finals_by_n(base, PAPER), finals_by_n(base, "ibvs_broyden")
    common = sorted(set(ours_b) & set(ibvs))
    listed = ", ".join(f"N={n}: {fmt(ours_b[n])} vs {fmt(ibvs[n])}" for n in common) or "–"
    lower = sum(ours_b[n] < ibvs[n] for n in common)
    rows.append(f"| baseline (ours): IBVS + Broyden Jacobian | – | paper's controller vs IBVS: {listed} | "
                f"reported: the paper's controller is lower for {lower} of {len(common)} module counts | – |")
    # timings
    cap = timings.get("capture")
    ours = ", ".join(f"{k} {v}" for k, v in cap.items()) + " (sim)" if cap else "–"
    rows.append(f"| data capture | grid ≈ 25 min, poses ≈ 5 min (physical rig) | {ours} | "
                f"reported, not compared (the sim does not settle in real time) | – |")
    train = timings.get("training") or {}
    rows.append(f"| training | controller ≈ 4 h, reconstructor ≈ 2 h (RTX 3070) | "
                f"{', '.join(f'{k} {v / 60:.1f} min' for k, v in train.items()) or '–'} | "
                f"reported, not compared (other hardware, other sizes) | – |")
    return rows


def gain_of(exp: dict | None, variant: str) -> float | None:
    """The gain K a variant ran with (metrics.json `gains`), None when unknown."""
    return None if exp is None else exp["metrics"].get("gains", {}).get(variant)


def variant_setting(exp: dict | None, variant: str, key: str) -> object | None:
    """A variant's configured value (the experiment's config.yaml, `exp.variants`), None when unknown."""
    path = None if exp is None else exp["dir"] / "config.yaml"
    if path is None or not path.is_file():
        return None
    return ((yaml.safe_load(path.read_text()) or {}).get("exp", {}).get("variants", {}).get(variant) or {}).get(key)


def null_step_text(exp: dict | None) -> str:
    weight = variant_setting(exp, OURS, "null_step_weight")
    decay = variant_setting(exp, OURS, "gain_decay_steps")
    text = "" if not weight else (
        f"Each step subtracts {fmt(float(weight), 2)} × the network's step toward the current masks themselves "
        "(the null step), which carries the bias a module's chain context puts into both readings. ")
    if decay:
        text += (f"The gain falls over a run as K / (1 + t / {fmt(float(decay), 0)}) at step t = 0, 1, …, so the "
                 "noisy readings near the target move the robot less and less. ")
    return text


def ours_rows(exps: dict[str, dict | None]) -> list[str]:
    """Issue 7's targets for `ours`, each beside `paper` on the same runs' conditions."""
    st, rep, pert, pay, ml = (exps.get(k) for k in ("structural", "repeatability", "perturbation", "payload",
                                                     "mask_loss"))
    ours, paper = finals_by_n(st, OURS), finals_by_n(st, PAPER)
    rows = ["| target | ours | paper | criterion | verdict |", "|---|---|---|---|---|"]
    r1, floor = ours.get(1), result(st, OURS, 1)
    floor = None if floor is None else floor["noise_floor_nmse_mean"]

    def without_floor(x: float | None) -> str:  # E[MSE] = shape error + floor, so this estimates the shape part
        return "–" if x is None or floor is None or floor >= 1 else fmt((x - floor) / (1 - floor), 3)

    rows.append(f"| N = 1 final NMSE (the metric's noise floor here: {fmt(floor, 3)}; in brackets with the floor "
                f"subtracted) | {fmt(r1, 3)} ({without_floor(r1)}) | {fmt(paper.get(1), 3)} "
                f"({without_floor(paper.get(1))}) | ≤ 0.05 | {verdict(None if r1 is None else r1 <= 0.05)} |")
    paired = {n: v for n, v in paired_finals(st, OURS, PAPER).items() if n >= 2}
    below = {n: 1 - o / p for n, (o, p, _) in paired.items() if p > 0}
    listed = ", ".join(f"N={n}: {100 * below[n]:.0f} % ({paired[n][0]:.2f} vs {paired[n][1]:.2f}, "
                       f"{paired[n][2]} postures)" for n in sorted(below)) or "–"
    rows.append(f"| N ≥ 2: ours below paper (postures both finished) | {listed} | – | ≥ 30 % lower at every N | "
                f"{verdict(None if not below else all(b >= 0.3 for b in below.values()))} |")
    for n, goal in ((3, 0.25), (5, 0.35)):
        rows.append(f"| goal: N = {n} final NMSE | {fmt(ours.get(n))} | {fmt(paper.get(n))} | ≤ {goal} | "
                    f"{verdict(None if ours.get(n) is None else ours[n] <= goal)} |")
    def tip5(series: str) -> float | None:
        r = result(st, series, 5)
        return None if r is None else r["final_tip_error_mm_mean"]

    two = finals_by_n(st, OURS_2VIEW)
    if two:
        listed = ", ".join(f"N={n}: {fmt(v)}" for n, v in sorted(two.items()))
        rows.append(f"| ours_2view final NMSE | {listed} | – | reported beside ours | – |")
    rows.append(f"| goal: N = 5 tip error, two views | ours_2view {fmt(tip5(OURS_2VIEW), 1)} mm (ours, one view: "
                f"{fmt(tip5(OURS), 1)} mm) | {fmt(tip5(PAPER), 1)} mm | ≤ 50 mm with two views | "
                f"{verdict(None if tip5(OURS_2VIEW) is None else tip5(OURS_2VIEW) <= 50)} |")
    ibvs = finals_by_n(exps.get("baseline"), "ibvs_broyden")
    common = sorted(set(ours) & set(ibvs))
    if common:
        listed = ", ".join(f"N={n}: {fmt(ours[n])} vs {fmt(ibvs[n])}" for n in common)
        rows.append(f"| ours (structural) vs the IBVS baseline (same targets) | {listed} | – | reported: ours lower "
                    f"for {sum(ours[n] < ibvs[n] for n in common)} of {len(common)} module counts | – |")
    nr, rr = top(rep, OURS)
    rows.append(f"| repeatability (N={nr}, twisted) | {pm(rr, nd=3)} | {pm(top(rep, PAPER)[1], nd=3)} | std ≤ 0.03 | "
                f"{verdict(None if rr is None else rr['final_nmse_std'] <= 0.03)} |")
    without, with_ = finals_by_n(ml, "ours_without_reconstruction"), finals_by_n(ml, "ours_with_reconstruction")
    for n in sorted(set(without) & set(with_) & set(ours)):
        ok = with_[n] <= 1.5 * max(ours[n], 1e-9) and without[n] >= with_[n] + 0.05
        rows.append(f"| mask loss N={n}: with → without reconstruction (normal {fmt(ours[n])}) | "
                    f"{fmt(with_[n])} → {fmt(without[n])} | {fmt(finals_by_n(ml, 'with_reconstruction').get(n))} → "
                    f"{fmt(finals_by_n(ml, 'without_reconstruction').get(n))} | with ≤ 1.5× normal, without clearly "
                    f"worse (≥ +0.05) | {verdict(ok)} |")
        # at N = 1 the image metric of a bend in depth reacts to a tenth of a volt on the muscles facing the
        # camera that hardly moves the tip, so the shape is judged beside it, against structural on the same targets
        tip_with = paired_tip_errors(ml, "ours_with_reconstruction", OURS, n, exp_b=st)
        tip_without = paired_tip_errors(ml, "ours_without_reconstruction", OURS, n, exp_b=st)
        paper_with = paired_tip_errors(ml, "with_reconstruction", PAPER, n, exp_b=st)
        paper_without = paired_tip_errors(ml, "without_reconstruction", PAPER, n, exp_b=st)
        if tip_with is not None and tip_without is not None:
            counts = f"{tip_with[2]}" if tip_without[2] == tip_with[2] else f"{tip_with[2]} / {tip_without[2]}"
            paper_shape = "–" if paper_with is None or paper_without is None else \
                f"{paper_with[0]:.1f} → {paper_without[0]:.1f} mm (normal {paper_with[1]:.1f})"
            rows.append(f"| mask loss N={n}, shape: final tip error with → without reconstruction (postures all "
                        f"finished) | {tip_with[0]:.1f} → {tip_without[0]:.1f} mm (normal {tip_with[1]:.1f} mm, "
                        f"{counts} postures) | {paper_shape} | with ≤ 1.5× normal | "
                        f"{verdict(tip_with[0] <= 1.5 * tip_with[1])} |")
    for exp, conds in ((pert, ("lighting", "obstacle", "affine")), (pay, ("payload",))):
        n, nominal = top(exp, OURS)
        for cond in conds:
            rc = result(exp, f"{OURS}:{cond}", n) if n else None
            pc = result(exp, f"{PAPER}:{cond}", n) if n else None
            ok = None if rc is None or nominal is None else \
                rc["final_nmse_mean"] <= 1.5 * nominal["final_nmse_mean"]
            scene = None if rc is None else rc.get("scene_change_nmse_mean")
            scored = "" if scene is None else (f" (against the target captured under {cond}; the scene alone adds "
                                               f"{fmt(scene)} against the nominal one)")
            rows.append(f"| {cond} (N={n}, nominal {pm(nominal)}) | {pm(rc)} | {pm(pc)} | ≤ 1.5× nominal{scored} | "
                        f"{verdict(ok)} |")
            # a load changes the shape at the target's voltages, so the image metric has a floor above nominal's;
            # the shape in world mm is judged beside it, for every condition
            ot, pt = (paired_tip_errors(exp, f"{v}:{cond}", v, n) for v in (OURS, PAPER))
            shape = "–" if ot is None else f"{ot[0]:.0f} vs {ot[1]:.0f} mm nominal ({ot[2]} postures)"
            two = paired_tip_errors(exp, f"{OURS_2VIEW}:{cond}", OURS_2VIEW, n)
            if two is not None:  # the side view: does it read what the condition does in depth?
                shape += f"; ours_2view {two[0]:.0f} vs {two[1]:.0f} mm ({two[2]})"
            floor = None if rc is None else rc.get("condition_floor_nmse_mean")
            why = "" if scene is not None else \
                f" (under {cond} the target's own voltages already give NMSE {fmt(floor)})"
            rows.append(f"| {cond}, shape: final tip error (N={n}, postures both finished) | {shape} | "
                        f"{'–' if pt is None else f'{pt[0]:.0f} vs {pt[1]:.0f} mm'} | ≤ 1.5× nominal{why} | "
                        f"{verdict(None if ot is None else ot[0] <= 1.5 * ot[1])} |")
    return rows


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


def perception_phrase(metrics: list[dict]) -> str:
    """The perception of every variant in one phrase, from each experiment's metrics: `perception` is {variant: mode},
    or one mode for all its `variants` when `perception=` was set for the whole run."""
    by_mode: dict[str, set[str]] = {}
    for m in metrics:
        modes = m["perception"] if isinstance(m["perception"], dict) else dict.fromkeys(m["variants"], m["perception"])
        for variant, mode in modes.items():
            by_mode.setdefault(str(mode), set()).add(variant)
    if len(by_mode) == 1:
        return f"{next(iter(by_mode))} for every variant"
    return "; ".join(f"{mode} for {', '.join(f'`{v}`' for v in sorted(vs))}" for mode, vs in sorted(by_mode.items()))


def build_summary(exp_root: Path, out_md: Path, figures: Path, capture_summary: Path | None = None,
                  learning_dir: Path | None = None) -> str:
    names = ("structural", "repeatability", "ablation", "perturbation", "payload", "mask_loss", "baseline")
    exps = {n: load_experiment(exp_root, n) for n in names}
    md_dir = out_md.parent
    ran = [e for e in exps.values() if e is not None]
    lines = ["# Experiments: results against the paper", ""]
    if not ran:
        lines += [f"No experiment results under `{exp_root}` (run `dvc repro` or `python -m src.run_experiment`)."]
        write_text(out_md, "\n".join(lines) + "\n")
        return "\n".join(lines)
    m0 = ran[0]["metrics"]
    perception = perception_phrase([e["metrics"] for e in ran])
    frames = m0.get("frames_per_capture", 1)
    lines += [f"Rig: **{m0['rig']}**; {m0['steps']} control steps per run; each capture the mean of {frames} camera "
              f"frame{'s' if frames != 1 else ''}; perception: {perception}. "
              "Normalized MSE = MSE(target, current) / MSE at step 0 (RGB, 0–255); "
              "mean ± std (sample) over target postures (or trials). \"Steps to 90 %\": first step of the mean "
              "curve reaching 90 % of its final reduction. The noise floor is MSE between two captures of the "
              "target pose, divided by the run's initial MSE: no controller can go below it. Tip/backbone "
              "errors (mm) and silhouette IoU are sim ground truth the paper could not measure.", "",
              "## Against the paper (SPEC §5)", "",
              "Rows describe the `paper` variant (the method as published).", "",
              *paper_rows(exps, load_timings(capture_summary, learning_dir)), "",
              "## Ours against the paper's method", "",
              "`ours`: canonical module frames (level base, fixed scale, neighbours suppressed), near + random "
              f"training pairs predicting Δv, K = {fmt(gain_of(exps.get('structural'), OURS), 2)}, trained on the "
              "level single-module grid as captured; at run "
              "time each target patch is turned onto the current module's base line, so a module makes up for "
              "the orientation error of the modules above it. " + null_step_text(exps.get("structural")) +
              "`ours_2view` adds the side camera's module silhouettes and also trains on the grid on depth-tilted "
              "bases and among passive (0 V) neighbours. Same rig, targets, perception and step budget as `paper`.",
              "",
              *ours_rows(exps), ""]
    figures.mkdir(parents=True, exist_ok=True)

    def section(title: str, exp: dict | None, body) -> None:
        lines.extend([f"## {title}", ""])
        if exp is None:
            lines.extend(["*Not run.*", ""])
            return
        m = exp["metrics"]
        lines.append(f"`reports/experiments/{exp['name']}/`: {m['runs_finished']}/{m['runs_planned']} runs finished, "
                     f"{m['wall_s']:.0f} s.")
        if m["failed_runs"]:
            lines.append(f"**{len(m['failed_runs'])} runs failed:** " +
                         "; ".join(f"`{f['run']}`: {f['error']}" for f in m["failed_runs"][:8]))
        lines.append("")
        body(exp)
        lines.append("")

    def structural(exp: dict) -> None:
        variants = [v for v in (OURS, OURS_2VIEW, PAPER) if v in exp["metrics"]["results"]]
        for v in variants:
            curves = curves_for(exp, lambda s, n, v=v: f"N={n}" if s == v else None)
            fig = plots.plot_curves(figures / f"structural_nmse_{v}.png", curves, f"Structural, {v}: normalized MSE "
                                    "per N (mean ± std over postures)", reference=0.4,
                                    reference_label="paper, N=5 final") if curves else None
            lines.extend([figure_link(fig, md_dir, f"structural curves, {v}"), ""])
        lines.extend([*per_n_table(exp, variants), "", "Per-module breakdown (final step, mean over postures):", "",
                      *breakdown_table(exp, variants), "", "Final normalized MSE by target posture (trials averaged):",
                      "", *posture_table(exp["runs"], variants, exp["metrics"].get("postures")), ""])
        for v in variants:
            grid = overlay_figure(figures / f"structural_overlays_{v}.png", exp,
                                  [(f"N={n}", lambda r, n=n, v=v: r["series"] == v and r["n_modules"] == n)
                                   for n in range(1, 6)])
            lines.extend([figure_link(grid, md_dir, f"structural overlays, {v}"), ""])

    def repeatability(exp: dict) -> None:
        curves = curves_for(exp, lambda s, n: f"{s} N={n}")
        fig = plots.plot_curves(figures / "repeatability_nmse.png", curves, "Repeatability (mean ± std over trials)",
                                reference=0.33, reference_label="paper 0.33") if curves else None
        finals: dict[str, list[float]] = {}
        for r in exp["runs"]:
            if r["status"] == "finished":
                finals.setdefault(r["series"], []).append(r["final_nmse"])
        listed = "; ".join(f"{s}: {', '.join(fmt(v, 3) for v in vs)}" for s, vs in finals.items()) or "–"
        lines.extend([figure_link(fig, md_dir, "repeatability curves"), "",
                      f"Final normalized MSE per trial: {listed}.", "",
                      *per_n_table(exp, [OURS, PAPER])])

    def ablation(exp: dict) -> None:
        groups = {label: {int(n): (r["final_nmse_mean"], r["final_nmse_std"])
                          for n, r in exp["metrics"]["results"].get(s, {}).items() if r["final_nmse_mean"] is not None}
                  for s, label in ((PAPER, "with augmentation"), (NOAUG, "without augmentation"))}
        fig = plots.plot_bars(figures / "ablation_final.png", groups, "Final error with and without augmentation") \
            if any(groups.values()) else None
        lines.extend([figure_link(fig, md_dir, "ablation bars"), "", *per_n_table(exp, [PAPER, NOAUG])])

    def perturbation(exp: dict) -> None:
        conds = exp["metrics"]["conditions"]
        curves = curves_for(exp, lambda s, n: (s.split(":", 1)[1] if ":" in s else "nominal") + (
            "" if s.split(":")[0] == PAPER else f" ({s.split(':')[0]})"))
        fig = plots.plot_curves(figures / "perturbation_nmse.png", curves, "Perturbations, 5 modules") \
            if curves else None
        grid = overlay_figure(figures / "perturbation_overlays.png", exp,
                              [(c, lambda r, c=c: r["condition"] == c) for c in conds])
        series = [v if c == "nominal" else f"{v}:{c}" for v in (OURS, PAPER) for c in conds]
        lines.extend([figure_link(fig, md_dir, "perturbation curves"), "",
                      *per_n_table(exp, series, scene_change=True), "",
                      "Targets are captured in the nominal scene and given to the controller as they are. The "
                      "image metric (MSE, IoU) compares each step with the target pose captured again under the "
                      "run's condition (dimmer, with the object in view, transformed), so it scores the robot's "
                      "shape in one scene, and its noise floor there is that capture against its repeat. The "
                      "column after it is what the scene alone adds against the nominal target, the floor the "
                      "image metric would have had against that one.", "",
                      figure_link(grid, md_dir, "perturbation overlays")])

    def payload(exp: dict) -> None:
        curves = curves_for(exp, lambda s, n: ("payload 0.5 kg" if s.endswith(":payload") else "no payload") + (
            "" if s.split(":")[0] == PAPER else f" ({s.split(':')[0]})"))
        fig = plots.plot_curves(figures / "payload_nmse.png", curves, "Payload, 5 modules (mean ± std over postures)") \
            if curves else None
        grid = overlay_figure(figures / "payload_overlays.png", exp,
                              [(c, lambda r, c=c: r["condition"] == c) for c in exp["metrics"]["conditions"]])
        lines.extend([figure_link(fig, md_dir, "payload curves"), "",
                      *per_n_table(exp, [s for v in (OURS, OURS_2VIEW, PAPER) for s in (v, f"{v}:payload")],
                                  condition_floor=True), "",
                      figure_link(grid, md_dir, "payload overlays")])

    def mask_loss(exp: dict) -> None:
        curves = curves_for(exp, lambda s, n: f"{s.replace('_', ' ')} N={n}")
        fig = plots.plot_curves(figures / "mask_loss_nmse.png", curves,
                                f"Mask loss ({exp['metrics']['mask_drop']['channel']} channel removed)") \
            if curves else None
        variants = exp["metrics"]["variants"]
        ns = sorted({r["n_modules"] for r in exp["runs"]})
        grid = overlay_figure(figures / "mask_loss_overlays.png", exp,
                              [(f"{v.replace('_', ' ')} N={n}",
                                lambda r, v=v, n=n: r["variant"] == v and r["n_modules"] == n)
                               for n in ns for v in variants])
        lines.extend([figure_link(fig, md_dir, "mask-loss curves"), "", *per_n_table(exp, variants), "",
                      figure_link(grid, md_dir, "mask-loss overlays")])

    def baseline(exp: dict) -> None:
        variants = exp["metrics"]["variants"]
        groups = {v: {int(n): (r["final_nmse_mean"], r["final_nmse_std"])
                      for n, r in exp["metrics"]["results"].get(v, {}).items() if r["final_nmse_mean"] is not None}
                  for v in variants}
        fig = plots.plot_bars(figures / "baseline_final.png", groups, "Final error: paper's controller vs IBVS") \
            if any(groups.values()) else None
        ns = sorted({r["n_modules"] for r in exp["runs"]})
        shown = sorted({ns[0], ns[len(ns) // 2], ns[-1]}) if ns else []
        curves = curves_for(exp, lambda s, n: f"{s} N={n}" if n in shown else None)
        fig2 = plots.plot_curves(figures / "baseline_nmse.png", curves,
                                 f"Paper's controller vs IBVS (N = {', '.join(map(str, shown))})") if curves else None
        probes = exp["metrics"].get("probe_captures", {})
        lines.extend([figure_link(fig, md_dir, "baseline bars"), "", figure_link(fig2, md_dir, "baseline curves"), "",
                      "The IBVS baseline also spent 3N probe captures before its first step "
                      f"({', '.join(f'{k}: {v} on the last run' for k, v in probes.items()) or 'none recorded'}); "
                      "both controllers then had the same number of control steps.", "",
                      *per_n_table(exp, variants)])

    section("Structural reconfiguration (paper Fig. 5a–b)", exps["structural"], structural)
    section("Repeatability (5 modules, twisted)", exps["repeatability"], repeatability)
    section("Augmentation ablation (paper Fig. 5c)", exps["ablation"], ablation)
    section("Visual perturbations (paper Fig. 6)", exps["perturbation"], perturbation)
    section("Payload (paper Fig. 7)", exps["payload"], payload)
    section("Mask loss (paper Fig. 8)", exps["mask_loss"], mask_loss)
    section("Baseline: IBVS with a Broyden Jacobian (ours)", exps["baseline"], baseline)
    text = "\n".join(lines).rstrip() + "\n"
    write_text(out_md, text)
    return text
