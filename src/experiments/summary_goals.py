"""The "Chain control at the goal" section: the chain-control targets, one column per learned variant.

Each variant is judged on the structural targets and on the 5-module experiments that list it ("not run" where
an experiment does not). Every criterion is one constant, read by both the test and the printed text; those the
"Ours against the paper's method" table judges too (repeatability, conditions, mask loss) are its constants.
"""

from __future__ import annotations

from src.experiments.metrics import combined_verdict, interval_verdict
from src.experiments.summary_data import OURS, OURS_2VIEW, PERTURBATIONS, paired_finals, paired_tip_errors, result, top
from src.experiments.summary_ours_rows import CONDITION_FACTOR, MASK_WITH_FACTOR, REPEAT_STD_MAX
from src.experiments.summary_tables import fmt, interval_word, margin, margin_word, pm, verdict, with_interval

VARIANTS = (OURS, "ours_backtrack", OURS_2VIEW)  # the chain controllers, in the order of the columns
NMSE_GOALS = ((1, 0.05), (2, 0.15), (3, 0.15), (5, 0.25))  # (N, final normalized MSE at most)
TIP_MM_MAX = {"front view": 45.0, "two views": 30.0}  # N = 5 final tip error at most, by the cameras read


def views(variant: str) -> str:
    return "two views" if variant.startswith(OURS_2VIEW) else "front view"


def _largest_n(exp: dict | None) -> int | None:
    """The largest N any of the variants ran in `exp` (the 5-module experiments' N, smaller on a smoke profile)."""
    return max((n for n in (top(exp, v)[0] for v in VARIANTS) if n is not None), default=None)


def _cell(value: str, word: str | None) -> str:
    return f"{value}: {interval_word(word)}" if value != "–" else "not run"


def _nmse_row(st: dict | None, n: int, goal: float) -> str:
    cells = [_cell(with_interval(result(st, v, n)),
                   interval_verdict((result(st, v, n) or {}).get("final_nmse_ci95"), goal)) for v in VARIANTS]
    return f"| structural N = {n} final NMSE [95 %] ≤ {goal:g} | " + " | ".join(cells) + " |"


def _tip_row(st: dict | None) -> str:
    cells = []
    for v in VARIANTS:
        r, goal = result(st, v, 5), TIP_MM_MAX[views(v)]
        cells.append(_cell(with_interval(r, "final_tip_error_mm", 1) + f" mm (≤ {goal:g})",
                           interval_verdict((r or {}).get("final_tip_error_mm_ci95"), goal)) if r else "not run")
    limits = " / ".join(f"{mm:g} mm ({v})" for v, mm in TIP_MM_MAX.items())
    return f"| structural N = 5 final tip error [95 %] ≤ {limits} | " + " | ".join(cells) + " |"


def _repeat_row(rep: dict | None) -> str:
    n = _largest_n(rep)
    cells = []
    for v in VARIANTS:
        _, r = top(rep, v)
        cells.append("not run" if r is None else
                     f"{pm(r, nd=3)}: {verdict(r['final_nmse_std'] <= REPEAT_STD_MAX)}")
    return f"| repeatability (N = {n or '–'}, twisted) std ≤ {REPEAT_STD_MAX:g} | " + " | ".join(cells) + " |"


def _condition_row(exp: dict | None, cond: str) -> str:
    """Both the image metric and the tip error under `cond` within the factor of nominal, paired on targets."""
    cells = []
    for v in VARIANTS:
        n = top(exp, v)[0]
        nmse = None if n is None else paired_finals(exp, f"{v}:{cond}", v).get(n)
        tip = None if n is None else paired_tip_errors(exp, f"{v}:{cond}", v, n)
        if nmse is None or tip is None:
            cells.append("not run")
            continue
        words = [interval_verdict(m["ci95"], 0.0) if m else None
                 for m in (margin(exp, f"{v}:{cond}", v, n, key, CONDITION_FACTOR)
                           for key in ("final_nmse", "final_tip_error_mm"))]
        cells.append(f"{fmt(nmse[0])} vs {fmt(nmse[1])}, {tip[0]:.0f} vs {tip[1]:.0f} mm: "
                     f"{interval_word(combined_verdict(words))}")
    n = _largest_n(exp)
    return (f"| {cond} (N = {n or '–'}): NMSE and tip error ≤ {CONDITION_FACTOR:g}× nominal, paired | " +
            " | ".join(cells) + " |")


def _mask_loss_row(ml: dict | None, st: dict | None, n: int) -> str:
    cells = []
    for v in VARIANTS:
        series = f"{v}_with_reconstruction"
        pair = paired_finals(ml, series, v, exp_b=st).get(n)
        if pair is None:
            cells.append("not run")
            continue
        kept = margin(ml, series, v, n, scale_b=MASK_WITH_FACTOR, exp_b=st)
        cells.append(f"{fmt(pair[0])} vs {fmt(pair[1])} normal: {margin_word(kept)}")
    return (f"| mask loss N = {n}, with reconstruction ≤ {MASK_WITH_FACTOR:g}× normal (structural), paired | " +
            " | ".join(cells) + " |")


def goal_rows(exps: dict[str, dict | None]) -> list[str]:
    st, ml = exps.get("structural"), exps.get("mask_loss")
    ns = sorted({int(r["n_modules"]) for r in ml["runs"]}) if ml else []
    return ["| target | " + " | ".join(f"`{v}`" for v in VARIANTS) + " |", "|---|" + "---|" * len(VARIANTS),
            *(_nmse_row(st, n, goal) for n, goal in NMSE_GOALS), _tip_row(st), _repeat_row(exps.get("repeatability")),
            *(_condition_row(exps.get("perturbation"), c) for c in PERTURBATIONS),
            _condition_row(exps.get("payload"), "payload"), *(_mask_loss_row(ml, st, n) for n in ns)]


def goals_section(exps: dict[str, dict | None]) -> list[str]:
    return ["## Chain control at the goal", "",
            "The chain-control targets, each variant on the targets it ran (paired where a criterion compares two "
            "runs of the same target). A verdict by an interval is **met** or **missed** when the whole 95 % "
            "interval lies on one side of the line, and within noise when it straddles it.", "",
            *goal_rows(exps), ""]
