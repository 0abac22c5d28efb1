"""The "Ours against the paper's method" section: what `ours` is, then its targets, each beside `paper` on
the same runs' conditions.

Each criterion is one constant below, read by both the test and the printed text.
"""

from __future__ import annotations

from src.experiments.metrics import combined_verdict, interval_verdict
from src.experiments.summary_data import (
    IBVS,
    MASK_WITH,
    MASK_WITHOUT,
    OURS,
    OURS_2VIEW,
    OURS_MASK_WITH,
    OURS_MASK_WITHOUT,
    PAPER,
    PERTURBATIONS,
    finals_by_n,
    gain_of,
    paired_finals,
    paired_tip_errors,
    result,
    top,
    variant_setting,
)
from src.experiments.summary_tables import (
    difference_text,
    fmt,
    interval_word,
    margin,
    margin_word,
    pm,
    verdict,
    with_interval,
)

N1_NMSE_MAX = 0.05
BELOW_PAPER_MIN = 0.3  # the fraction by which ours must end below paper at every N ≥ 2
GOALS = ((3, 0.25), (5, 0.35))  # (N, final NMSE at most)
TWO_VIEW_TIP_MM_MAX = 50
REPEAT_STD_MAX = 0.03
MASK_WITH_FACTOR = 1.5  # with reconstruction, at most this times the normal (no mask lost) error
MASK_WORSE_NMSE = 0.05  # without it, at least this much worse than with
CONDITION_FACTOR = 1.5  # under a condition, at most this times the nominal error


def null_step_text(exp: dict | None) -> str:
    """The null step and the gain decay of `ours`, from its config, when it ran with them."""
    weight = variant_setting(exp, OURS, "null_step_weight")
    decay = variant_setting(exp, OURS, "gain_decay_steps")
    text = "" if not weight else (
        f"Each step subtracts {fmt(float(weight), 2)} × the network's step toward the current masks themselves "
        "(the null step), which carries the bias a module's chain context puts into both readings. ")
    if decay:
        text += (f"The gain falls over a run as K / (1 + t / {fmt(float(decay), 0)}) at step t = 0, 1, …, so the "
                 "noisy readings near the target move the robot less and less. ")
    return text


def ours_intro(st: dict | None) -> str:
    return ("`ours`: canonical module frames (level base, fixed scale, neighbours suppressed), near + random "
            f"training pairs predicting Δv, K = {fmt(gain_of(st, OURS), 2)}, trained on the "
            "level single-module grid as captured; at run "
            "time each target patch is turned onto the current module's base line, so a module makes up for "
            "the orientation error of the modules above it. " + null_step_text(st) +
            "`ours_2view` adds the side camera's module silhouettes and also trains on the grid on depth-tilted "
            "bases and among passive (0 V) neighbours. Same rig, targets, perception and step budget as `paper`.")


def _without_floor(x: float | None, floor: float | None) -> str:
    """E[MSE] = shape error + floor, so this estimates the shape part."""
    return "–" if x is None or floor is None or floor >= 1 else fmt((x - floor) / (1 - floor), 3)


def _ci(st: dict | None, series: str, n: int, key: str = "final_nmse") -> list[float] | None:
    r = result(st, series, n)
    return None if r is None else r.get(f"{key}_ci95")


def n1_row(st: dict | None) -> str:
    r1, p1 = finals_by_n(st, OURS).get(1), finals_by_n(st, PAPER).get(1)
    at_1 = result(st, OURS, 1)
    floor = None if at_1 is None else at_1["noise_floor_nmse_mean"]
    return (f"| N = 1 final NMSE [95 % interval] (the metric's noise floor here: {fmt(floor, 3)}; in brackets with "
            f"the floor subtracted) | {with_interval(at_1, nd=3)} ({_without_floor(r1, floor)}) | {fmt(p1, 3)} "
            f"({_without_floor(p1, floor)}) | ≤ {N1_NMSE_MAX:g} | "
            f"{interval_word(interval_verdict(_ci(st, OURS, 1), N1_NMSE_MAX))} |")


def below_paper_row(st: dict | None) -> str:
    paired = {n: v for n, v in paired_finals(st, OURS, PAPER).items() if n >= 2}
    below = {n: 1 - o / p for n, (o, p, _) in paired.items() if p > 0}
    # ours − (1 − BELOW_PAPER_MIN) · paper on the targets both finished: below zero, lower by at least the fraction
    margins = {n: margin(st, OURS, PAPER, n, scale_b=1 - BELOW_PAPER_MIN) for n in sorted(below)}
    listed = ", ".join(f"N={n}: {100 * below[n]:.0f} % ({paired[n][0]:.2f} vs {paired[n][1]:.2f}; margin "
                       f"{difference_text(margins[n], 2)})" for n in sorted(below)) or "–"
    word = combined_verdict([interval_verdict(m["ci95"], 0.0) for m in margins.values() if m is not None])
    return (f"| N ≥ 2: ours below paper (targets both finished; margin: ours − {1 - BELOW_PAPER_MIN:g} × paper, "
            f"paired) | {listed} | – | ≥ {100 * BELOW_PAPER_MIN:.0f} % lower at every N | {interval_word(word)} |")


def goal_rows(st: dict | None) -> list[str]:
    paper = finals_by_n(st, PAPER)
    return [f"| goal: N = {n} final NMSE [95 % interval] | {with_interval(result(st, OURS, n))} | "
            f"{fmt(paper.get(n))} | ≤ {goal} | {interval_word(interval_verdict(_ci(st, OURS, n), goal))} |"
            for n, goal in GOALS]


def _tip5(st: dict | None, series: str) -> float | None:
    r = result(st, series, 5)
    return None if r is None else r["final_tip_error_mm_mean"]


def two_view_rows(st: dict | None) -> list[str]:
    two = finals_by_n(st, OURS_2VIEW)
    rows = [f"| ours_2view final NMSE | {', '.join(f'N={n}: {fmt(v)}' for n, v in sorted(two.items()))} | – | "
            "reported beside ours | – |"] if two else []
    tip_word = interval_verdict(_ci(st, OURS_2VIEW, 5, "final_tip_error_mm"), TWO_VIEW_TIP_MM_MAX)
    rows.append(f"| goal: N = 5 tip error [95 % interval], two views | ours_2view "
                f"{with_interval(result(st, OURS_2VIEW, 5), 'final_tip_error_mm', 1)} mm (ours, one view: "
                f"{fmt(_tip5(st, OURS), 1)} mm) | {fmt(_tip5(st, PAPER), 1)} mm | "
                f"≤ {TWO_VIEW_TIP_MM_MAX} mm with two views | "
                f"{interval_word(tip_word)} |")
    return rows


def ibvs_rows(st: dict | None, base: dict | None) -> list[str]:
    ours, ibvs = finals_by_n(st, OURS), finals_by_n(base, IBVS)
    common = sorted(set(ours) & set(ibvs))
    if not common:
        return []
    listed = ", ".join(f"N={n}: {fmt(ours[n])} vs {fmt(ibvs[n])}" for n in common)
    return [f"| ours (structural) vs the IBVS baseline (same targets) | {listed} | – | reported: ours lower "
            f"for {sum(ours[n] < ibvs[n] for n in common)} of {len(common)} module counts | – |"]


def repeatability_row(rep: dict | None) -> str:
    nr, rr = top(rep, OURS)
    return (f"| repeatability (N={nr}, twisted) | {pm(rr, nd=3)} | {pm(top(rep, PAPER)[1], nd=3)} | "
            f"std ≤ {REPEAT_STD_MAX:g} | {verdict(None if rr is None else rr['final_nmse_std'] <= REPEAT_STD_MAX)} |")


def _mask_loss_nmse_row(ml: dict, st: dict | None, n: int, normal: float) -> str:
    """Both paired on the same targets: with − 1.5 × normal (structural) below zero, and without − with at
    least the worsening."""
    with_, without = finals_by_n(ml, OURS_MASK_WITH)[n], finals_by_n(ml, OURS_MASK_WITHOUT)[n]
    kept = margin(ml, OURS_MASK_WITH, OURS, n, scale_b=MASK_WITH_FACTOR, exp_b=st)
    worse = margin(ml, OURS_MASK_WITHOUT, OURS_MASK_WITH, n)
    word = combined_verdict([None if kept is None else interval_verdict(kept["ci95"], 0.0),
                             None if worse is None else interval_verdict(worse["ci95"], MASK_WORSE_NMSE, below=False)])
    return (f"| mask loss N={n}: with → without reconstruction (normal {fmt(normal)}; paired: with − "
            f"{MASK_WITH_FACTOR:g} × normal {difference_text(kept, 2)}, without − with {difference_text(worse, 2)}) | "
            f"{fmt(with_)} → {fmt(without)} | "
            f"{fmt(finals_by_n(ml, MASK_WITH).get(n))} → {fmt(finals_by_n(ml, MASK_WITHOUT).get(n))} | with ≤ "
            f"{MASK_WITH_FACTOR:g}× normal, without clearly worse (≥ +{MASK_WORSE_NMSE:g}) | {interval_word(word)} |")


def _mask_loss_shape_rows(ml: dict, st: dict | None, n: int) -> list[str]:
    """At N = 1 the image metric of a bend in depth reacts to a tenth of a volt on the muscles facing the
    camera that hardly moves the tip, so the shape is judged beside it, against structural on the same targets."""
    tip_with = paired_tip_errors(ml, OURS_MASK_WITH, OURS, n, exp_b=st)
    tip_without = paired_tip_errors(ml, OURS_MASK_WITHOUT, OURS, n, exp_b=st)
    if tip_with is None or tip_without is None:
        return []
    paper_with = paired_tip_errors(ml, MASK_WITH, PAPER, n, exp_b=st)
    paper_without = paired_tip_errors(ml, MASK_WITHOUT, PAPER, n, exp_b=st)
    counts = f"{tip_with[2]}" if tip_without[2] == tip_with[2] else f"{tip_with[2]} / {tip_without[2]}"
    paper_shape = "–" if paper_with is None or paper_without is None else \
        f"{paper_with[0]:.1f} → {paper_without[0]:.1f} mm (normal {paper_with[1]:.1f})"
    return [f"| mask loss N={n}, shape: final tip error with → without reconstruction (postures all "
            f"finished) | {tip_with[0]:.1f} → {tip_without[0]:.1f} mm (normal {tip_with[1]:.1f} mm, "
            f"{counts} postures) | {paper_shape} | with ≤ {MASK_WITH_FACTOR:g}× normal | "
            f"{margin_word(margin(ml, OURS_MASK_WITH, OURS, n, 'final_tip_error_mm', MASK_WITH_FACTOR, st))} |"]


def mask_loss_rows(ml: dict | None, st: dict | None) -> list[str]:
    ours = finals_by_n(st, OURS)
    rows = []
    for n in sorted(set(finals_by_n(ml, OURS_MASK_WITHOUT)) & set(finals_by_n(ml, OURS_MASK_WITH)) & set(ours)):
        rows += [_mask_loss_nmse_row(ml, st, n, ours[n]), *_mask_loss_shape_rows(ml, st, n)]
    return rows


def _condition_nmse_row(exp: dict | None, cond: str, n: int | None, nominal: dict | None) -> str:
    rc = result(exp, f"{OURS}:{cond}", n) if n else None
    pc = result(exp, f"{PAPER}:{cond}", n) if n else None
    word = margin_word(margin(exp, f"{OURS}:{cond}", OURS, n, scale_b=CONDITION_FACTOR)) if n else "not measured"
    scene = None if rc is None else rc.get("scene_change_nmse_mean")
    scored = "" if scene is None else (f" (against the target captured under {cond}; the scene alone adds "
                                       f"{fmt(scene)} against the nominal one)")
    return (f"| {cond} (N={n}, nominal {pm(nominal)}) | {pm(rc)} | {pm(pc)} | ≤ {CONDITION_FACTOR:g}× nominal"
            f"{scored} | {word} |")


def _condition_shape_row(exp: dict | None, cond: str, n: int | None) -> str:
    """A load changes the shape at the target's voltages, so the image metric has a floor above nominal's;
    the shape in world mm is judged beside it, for every condition."""
    rc = result(exp, f"{OURS}:{cond}", n) if n else None
    ot, pt = (paired_tip_errors(exp, f"{v}:{cond}", v, n) for v in (OURS, PAPER))
    shape = "–" if ot is None else f"{ot[0]:.0f} vs {ot[1]:.0f} mm nominal ({ot[2]} postures)"
    two = paired_tip_errors(exp, f"{OURS_2VIEW}:{cond}", OURS_2VIEW, n)
    if two is not None:  # the side view: does it read what the condition does in depth?
        shape += f"; ours_2view {two[0]:.0f} vs {two[1]:.0f} mm ({two[2]})"
    scene = None if rc is None else rc.get("scene_change_nmse_mean")
    floor = None if rc is None else rc.get("condition_floor_nmse_mean")
    why = "" if scene is not None else f" (under {cond} the target's own voltages already give NMSE {fmt(floor)})"
    word = margin_word(margin(exp, f"{OURS}:{cond}", OURS, n, "final_tip_error_mm", CONDITION_FACTOR)) \
        if n else "not measured"
    return (f"| {cond}, shape: final tip error (N={n}, postures both finished) | {shape} | "
            f"{'–' if pt is None else f'{pt[0]:.0f} vs {pt[1]:.0f} mm'} | ≤ {CONDITION_FACTOR:g}× nominal{why} | "
            f"{word} |")


def condition_rows(exp: dict | None, conds: tuple[str, ...]) -> list[str]:
    n, nominal = top(exp, OURS)
    return [row for cond in conds for row in (_condition_nmse_row(exp, cond, n, nominal),
                                              _condition_shape_row(exp, cond, n))]


def ours_rows(exps: dict[str, dict | None]) -> list[str]:
    """The targets of `ours`, row by row."""
    st = exps.get("structural")
    return ["| target | ours | paper | criterion | verdict |", "|---|---|---|---|---|",
            n1_row(st), below_paper_row(st), *goal_rows(st), *two_view_rows(st),
            *ibvs_rows(st, exps.get("baseline")), repeatability_row(exps.get("repeatability")),
            *mask_loss_rows(exps.get("mask_loss"), st), *condition_rows(exps.get("perturbation"), PERTURBATIONS),
            *condition_rows(exps.get("payload"), ("payload",))]
