"""The "Against the paper" table (SPEC §5): per row the paper's figure, the `paper` variant on this rig, the
criterion and whether it is met.

Each criterion is one constant below, read by both the test and the printed text.
"""

from __future__ import annotations

import numpy as np

from src.experiments.summary_data import (
    IBVS,
    MASK_WITH,
    MASK_WITHOUT,
    NOAUG,
    PAPER,
    PAYLOAD_KG,
    PERTURBATIONS,
    finals_by_n,
    grows,
    result,
    top,
)
from src.experiments.summary_tables import fmt, n_note, pm, verdict

TOL = 0.1  # absolute normalized-MSE tolerance used by "comparable" and "≈"
PAPER_N5_NMSE = 0.4  # the paper's 5-module final error (Fig. 5b)
PAPER_REPEAT_NMSE = 0.33  # its 5-module twisted target over 5 trials (Fig. 6)
N5_NMSE_MAX = round(PAPER_N5_NMSE + TOL, 3)
REPEAT_NMSE_MAX = round(PAPER_REPEAT_NMSE + TOL, 3)
REPEAT_STD_MAX = 0.05
CONVERGENCE_STEPS_MAX = 5
MASK_LOSS_STILL_NMSE = 0.8  # without reconstruction the robot "hardly moves"
MASK_LOSS_GAIN_NMSE = 0.05  # how far below that reconstruction must bring it


def final_error_row(st: dict | None) -> str:
    n5, r5 = top(st, PAPER)
    ok = None if r5 is None else r5["final_nmse_mean"] <= N5_NMSE_MAX
    return (f"| 5-module final error | NMSE ≈ {PAPER_N5_NMSE:g} | {pm(r5)} over {r5['runs'] if r5 else 0} postures"
            f"{n_note(n5, st)} | mean ≤ {N5_NMSE_MAX:g} | {verdict(ok)} |")


def repeatability_row(rep: dict | None) -> str:
    nr, rr = top(rep, PAPER)
    ok = None if rr is None else (rr["final_nmse_mean"] <= REPEAT_NMSE_MAX and rr["final_nmse_std"] <= REPEAT_STD_MAX)
    return (f"| 5-module twisted, 5 trials | {PAPER_REPEAT_NMSE:g} ± 0.01 | {pm(rr, nd=3)} over "
            f"{rr['runs'] if rr else 0} runs{n_note(nr, rep)} | mean ≤ {REPEAT_NMSE_MAX:g} and std ≤ "
            f"{REPEAT_STD_MAX:g} | {verdict(ok)} |")


def convergence_row(st: dict | None) -> str:
    steps = {int(n): r["steps_to_90pct"] for n, r in (st["metrics"]["results"].get(PAPER, {}) if st else {}).items()}
    known = [s for s in steps.values() if s is not None]
    ok = None if not steps else (len(known) == len(steps) and max(known) <= CONVERGENCE_STEPS_MAX)
    listed = ", ".join(f"N={n}: {'no reduction' if s is None else s}" for n, s in sorted(steps.items())) or "–"
    return (f"| convergence | ≈ 4 steps (20 s at 0.2 Hz) | steps to 90 % of the final reduction: {listed} | "
            f"≤ {CONVERGENCE_STEPS_MAX} steps for every N | {verdict(ok)} |")


def ablation_row(abl: dict | None) -> str:
    aug, noaug = finals_by_n(abl, PAPER), finals_by_n(abl, NOAUG)
    rises, common = grows(noaug), sorted(set(aug) & set(noaug))
    chains = [n for n in common if n >= 2]
    helps = None if not chains else float(np.mean([noaug[n] - aug[n] for n in chains])) > 0
    ok = None if rises is None or helps is None else (rises and helps)
    listed = ", ".join(f"N={n}: {fmt(aug[n])} vs {fmt(noaug[n])}" for n in common) or "–"
    return (f"| augmentation ablation | without augmentation the error grows with N | with vs without: {listed} | "
            f"no-aug error rises with N (slope > 0) and exceeds aug on average for N ≥ 2 | {verdict(ok)} |")


def perturbation_rows(pert: dict | None) -> list[str]:
    n_p, nominal = top(pert, PAPER)
    rows = []
    for cond in PERTURBATIONS:
        rc = result(pert, f"{PAPER}:{cond}", n_p) if n_p else None
        ok = None if rc is None or nominal is None else rc["final_nmse_mean"] <= nominal["final_nmse_mean"] + TOL
        rows.append(f"| perturbation: {cond} (5 modules) | converges to a level comparable to normal | "
                    f"{pm(rc)} vs nominal {pm(nominal)}{n_note(n_p, pert, f'{PAPER}:{cond}')} | "
                    f"within +{TOL} of nominal | {verdict(ok)} |")
    return rows


def payload_row(pay: dict | None) -> str:
    n_w, p0 = top(pay, PAPER)
    p1 = result(pay, f"{PAPER}:payload", n_w) if n_w else None
    ok = None if p0 is None or p1 is None else (abs(p1["final_nmse_mean"] - p0["final_nmse_mean"]) <= TOL
                                                and p1["final_nmse_std"] > p0["final_nmse_std"])
    return (f"| payload {PAYLOAD_KG * 1000:.0f} g | mean final error comparable, larger spread across postures | "
            f"{pm(p1)} vs {pm(p0)} without{n_note(n_w, pay, f'{PAPER}:payload')} | means within {TOL}, "
            f"std larger | {verdict(ok)} |")


def mask_loss_row(ml: dict | None) -> str:
    without, with_ = finals_by_n(ml, MASK_WITHOUT), finals_by_n(ml, MASK_WITH)
    common = sorted(set(without) & set(with_))
    ok = None
    if common:
        still = float(np.mean([without[n] for n in common]))
        better = float(np.mean([without[n] - with_[n] for n in common]))
        ok = still >= MASK_LOSS_STILL_NMSE and better >= MASK_LOSS_GAIN_NMSE
    listed = ", ".join(f"N={n}: {fmt(without[n])} → {fmt(with_[n])}" for n in common) or "–"
    return (f"| mask loss | without reconstruction the robot hardly moves; with it the error decreases | "
            f"final NMSE without → with: {listed} | without ≥ {MASK_LOSS_STILL_NMSE:g} on average, with at least "
            f"{MASK_LOSS_GAIN_NMSE:g} below it | {verdict(ok)} |")


def baseline_row(base: dict | None) -> str:
    """No paper figure: which controller ends lower, per N."""
    paper, ibvs = finals_by_n(base, PAPER), finals_by_n(base, IBVS)
    common = sorted(set(paper) & set(ibvs))
    listed = ", ".join(f"N={n}: {fmt(paper[n])} vs {fmt(ibvs[n])}" for n in common) or "–"
    lower = sum(paper[n] < ibvs[n] for n in common)
    return (f"| baseline (ours): IBVS + Broyden Jacobian | – | paper's controller vs IBVS: {listed} | "
            f"reported: the paper's controller is lower for {lower} of {len(common)} module counts | – |")


def timing_rows(timings: dict) -> list[str]:
    cap = timings.get("capture")
    captured = ", ".join(f"{k} {v}" for k, v in cap.items()) + " (sim)" if cap else "–"
    train = timings.get("training") or {}
    trained = ", ".join(f"{k} {v / 60:.1f} min" for k, v in train.items()) or "–"
    return [f"| data capture | grid ≈ 25 min, poses ≈ 5 min (physical rig) | {captured} | "
            f"reported, not compared (the sim does not settle in real time) | – |",
            f"| training | controller ≈ 4 h, reconstructor ≈ 2 h (RTX 3070) | {trained} | "
            f"reported, not compared (other hardware, other sizes) | – |"]


def paper_rows(exps: dict[str, dict | None], timings: dict) -> list[str]:
    """SPEC §5, row by row."""
    return ["| what | paper | this rig, `paper` variant | criterion | verdict |", "|---|---|---|---|---|",
            final_error_row(exps.get("structural")), repeatability_row(exps.get("repeatability")),
            convergence_row(exps.get("structural")), ablation_row(exps.get("ablation")),
            *perturbation_rows(exps.get("perturbation")), payload_row(exps.get("payload")),
            mask_loss_row(exps.get("mask_loss")), baseline_row(exps.get("baseline")), *timing_rows(timings)]
