"""The sections of reports/summary.md, one function each, in the order `SECTIONS` gives the experiments.

An experiment section's body gets (experiment, figures folder, markdown folder) and returns its lines;
`experiment_section` adds the heading, the run counts and failures, or "Not run".
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from src.experiments import plots
from src.experiments.summary_data import NOAUG, OURS, OURS_2VIEW, PAPER, PAYLOAD_KG, final_bars
from src.experiments.summary_figures import curves_for, figure_link, overlay_figure
from src.experiments.summary_ours_rows import ours_intro, ours_rows
from src.experiments.summary_paper_rows import PAPER_N5_NMSE, PAPER_REPEAT_NMSE, paper_rows
from src.experiments.summary_tables import (
    breakdown_table,
    fmt,
    paired_table,
    per_n_table,
    perception_phrase,
    posture_table,
)

Body = Callable[[dict, Path, Path], list[str]]


def intro_section(ran: list[dict]) -> list[str]:
    """The rig, the run set-up and what every metric means, from the first experiment that ran."""
    m0 = ran[0]["metrics"]
    perception = perception_phrase([e["metrics"] for e in ran])
    frames = m0.get("frames_per_capture", 1)
    return [f"Rig: **{m0['rig']}**; {m0['steps']} control steps per run; each capture the mean of {frames} camera "
            f"frame{'s' if frames != 1 else ''}; perception: {perception}. "
            "Normalized MSE = MSE(target, current) / MSE at step 0 (RGB, 0–255); "
            "mean ± std (sample) over target postures (or trials). \"Steps to 90 %\": first step of the mean "
            "curve reaching 90 % of its final reduction. The noise floor is MSE between two captures of the "
            "target pose, divided by the run's initial MSE: no controller can go below it. Tip/backbone "
            "errors (mm) and silhouette IoU are sim ground truth the paper could not measure. Intervals are 95 % "
            "percentile-bootstrap intervals of the mean over targets (named postures and seeded random poses); a "
            "verdict on a line reads **met** when the interval lies on its good side, **missed** when it lies on "
            "the other, and within noise when it straddles the line.", ""]


def paper_section(exps: dict[str, dict | None], timings: dict) -> list[str]:
    return ["## Against the paper (SPEC §5)", "", "Rows describe the `paper` variant (the method as published).", "",
            *paper_rows(exps, timings), ""]


def ours_section(exps: dict[str, dict | None]) -> list[str]:
    return ["## Ours against the paper's method", "", ours_intro(exps.get("structural")), "", *ours_rows(exps), ""]


def experiment_section(title: str, exp: dict | None, body: Body, figures: Path, md_dir: Path) -> list[str]:
    lines = [f"## {title}", ""]
    if exp is None:
        return [*lines, "*Not run.*", ""]
    m = exp["metrics"]
    lines.append(f"`reports/experiments/{exp['name']}/`: {m['runs_finished']}/{m['runs_planned']} runs finished, "
                 f"{m['steps_skipped']} steps held on a module miscount, {m['wall_s']:.0f} s.")
    if m["failed_runs"]:
        lines.append(f"**{len(m['failed_runs'])} runs failed:** " +
                     "; ".join(f"`{f['run']}`: {f['error']}" for f in m["failed_runs"][:8]))
    return [*lines, "", *body(exp, figures, md_dir), ""]


def _variant_label(series: str) -> str:
    """" (variant)" for a series of another variant than `paper`."""
    return "" if series.split(":")[0] == PAPER else f" ({series.split(':')[0]})"


def structural_variants(results: dict) -> tuple[list[str], list[tuple[str, str]]]:
    """The structural variants in table order (ours, ours_2view, paper, then any further one, e.g. ours_servo) and
    the pairs compared: a further variant with the one it extends (ours_2view_servo: ours_2view) and with paper."""
    known = [v for v in (OURS, OURS_2VIEW, PAPER) if v in results]
    extra = sorted(v for v in results if ":" not in v and v not in known)
    base = {v: max((k for k in (OURS, OURS_2VIEW) if v.startswith(f"{k}_")), key=len, default=OURS) for v in extra}
    variants = [*known, *extra]
    pairs = [(a, b) for a, b in ((OURS, PAPER), (OURS_2VIEW, OURS), (OURS_2VIEW, PAPER),
                                 *((v, base[v]) for v in extra), *((v, PAPER) for v in extra))
             if {a, b} <= set(variants)]
    return variants, pairs


def structural(exp: dict, figures: Path, md_dir: Path) -> list[str]:
    variants, pairs = structural_variants(exp["metrics"]["results"])
    lines = []
    for v in variants:
        curves = curves_for(exp, lambda s, n, v=v: f"N={n}" if s == v else None)
        fig = plots.plot_curves(figures / f"structural_nmse_{v}.png", curves, f"Structural, {v}: normalized MSE "
                                "per N (mean ± std over postures)", reference=PAPER_N5_NMSE,
                                reference_label="paper, N=5 final") if curves else None
        lines.extend([figure_link(fig, md_dir, f"structural curves, {v}"), ""])
    if pairs:
        lines.extend(["Final normalized MSE, paired on the targets both finished (trials averaged): the mean "
                      "difference with its 95 % bootstrap interval; below zero, the first ends closer to its "
                      "targets.", "", *paired_table(exp, pairs), ""])
    lines.extend([*per_n_table(exp, variants), "", "Per-module breakdown (final step, mean over postures):", "",
                  *breakdown_table(exp, variants), "", "Final normalized MSE by target posture (trials averaged):",
                  "", *posture_table(exp["runs"], variants, exp["metrics"].get("postures")), ""])
    for v in variants:
        grid = overlay_figure(figures / f"structural_overlays_{v}.png", exp,
                              [(f"N={n}", lambda r, n=n, v=v: r["series"] == v and r["n_modules"] == n)
                               for n in range(1, 6)])
        lines.extend([figure_link(grid, md_dir, f"structural overlays, {v}"), ""])
    return lines


def repeatability(exp: dict, figures: Path, md_dir: Path) -> list[str]:
    curves = curves_for(exp, lambda s, n: f"{s} N={n}")
    fig = plots.plot_curves(figures / "repeatability_nmse.png", curves, "Repeatability (mean ± std over trials)",
                            reference=PAPER_REPEAT_NMSE, reference_label=f"paper {PAPER_REPEAT_NMSE:g}") \
        if curves else None
    finals: dict[str, list[float]] = {v: [] for v in exp["metrics"]["variants"]}  # in the config's order
    for r in exp["runs"]:
        if r["status"] == "finished":
            finals.setdefault(r["series"], []).append(r["final_nmse"])
    listed = "; ".join(f"{s}: {', '.join(fmt(v, 3) for v in vs)}" for s, vs in finals.items() if vs) or "–"
    return [figure_link(fig, md_dir, "repeatability curves"), "", f"Final normalized MSE per trial: {listed}.", "",
            *per_n_table(exp, exp["metrics"]["variants"])]


def ablation(exp: dict, figures: Path, md_dir: Path) -> list[str]:
    groups = final_bars(exp, {PAPER: "with augmentation", NOAUG: "without augmentation"})
    fig = plots.plot_bars(figures / "ablation_final.png", groups, "Final error with and without augmentation") \
        if any(groups.values()) else None
    return [figure_link(fig, md_dir, "ablation bars"), "", *per_n_table(exp, [PAPER, NOAUG])]


def perturbation(exp: dict, figures: Path, md_dir: Path) -> list[str]:
    conds = exp["metrics"]["conditions"]
    curves = curves_for(exp, lambda s, n: (s.split(":", 1)[1] if ":" in s else "nominal") + _variant_label(s))
    fig = plots.plot_curves(figures / "perturbation_nmse.png", curves, "Perturbations, 5 modules") \
        if curves else None
    grid = overlay_figure(figures / "perturbation_overlays.png", exp,
                          [(c, lambda r, c=c: r["condition"] == c) for c in conds])
    series = [v if c == "nominal" else f"{v}:{c}" for v in exp["metrics"]["variants"] for c in conds]
    return [figure_link(fig, md_dir, "perturbation curves"), "",
            *per_n_table(exp, series, scene_change=True), "",
            "Targets are captured in the nominal scene and given to the controller as they are. The "
            "image metric (MSE, IoU) compares each step with the target pose captured again under the "
            "run's condition (dimmer, with the object in view, transformed), so it scores the robot's "
            "shape in one scene, and its noise floor there is that capture against its repeat. The "
            "column after it is what the scene alone adds against the nominal target, the floor the "
            "image metric would have had against that one.", "",
            figure_link(grid, md_dir, "perturbation overlays")]


def payload(exp: dict, figures: Path, md_dir: Path) -> list[str]:
    curves = curves_for(exp, lambda s, n: (f"payload {PAYLOAD_KG:g} kg" if s.endswith(":payload") else "no payload")
                        + _variant_label(s))
    fig = plots.plot_curves(figures / "payload_nmse.png", curves, "Payload, 5 modules (mean ± std over postures)") \
        if curves else None
    grid = overlay_figure(figures / "payload_overlays.png", exp,
                          [(c, lambda r, c=c: r["condition"] == c) for c in exp["metrics"]["conditions"]])
    return [figure_link(fig, md_dir, "payload curves"), "",
            *per_n_table(exp, [s for v in exp["metrics"]["variants"] for s in (v, f"{v}:payload")],
                         condition_floor=True), "",
            figure_link(grid, md_dir, "payload overlays")]


def mask_loss(exp: dict, figures: Path, md_dir: Path) -> list[str]:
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
    return [figure_link(fig, md_dir, "mask-loss curves"), "", *per_n_table(exp, variants), "",
            figure_link(grid, md_dir, "mask-loss overlays")]


def baseline(exp: dict, figures: Path, md_dir: Path) -> list[str]:
    variants = exp["metrics"]["variants"]
    groups = final_bars(exp, {v: v for v in variants})
    fig = plots.plot_bars(figures / "baseline_final.png", groups, "Final error: paper's controller vs IBVS") \
        if any(groups.values()) else None
    ns = sorted({r["n_modules"] for r in exp["runs"]})
    shown = sorted({ns[0], ns[len(ns) // 2], ns[-1]}) if ns else []
    curves = curves_for(exp, lambda s, n: f"{s} N={n}" if n in shown else None)
    fig2 = plots.plot_curves(figures / "baseline_nmse.png", curves,
                             f"Paper's controller vs IBVS (N = {', '.join(map(str, shown))})") if curves else None
    probes = exp["metrics"].get("probe_captures", {})
    return [figure_link(fig, md_dir, "baseline bars"), "", figure_link(fig2, md_dir, "baseline curves"), "",
            "The IBVS baseline also spent 3N probe captures before its first step "
            f"({', '.join(f'{k}: {v} on the last run' for k, v in probes.items()) or 'none recorded'}); "
            "both controllers then had the same number of control steps.", "",
            *per_n_table(exp, variants)]


SECTIONS: tuple[tuple[str, str, Body], ...] = (
    ("Structural reconfiguration (paper Fig. 5a–b)", "structural", structural),
    ("Repeatability (5 modules, twisted)", "repeatability", repeatability),
    ("Augmentation ablation (paper Fig. 5c)", "ablation", ablation),
    ("Visual perturbations (paper Fig. 6)", "perturbation", perturbation),
    ("Payload (paper Fig. 7)", "payload", payload),
    ("Mask loss (paper Fig. 8)", "mask_loss", mask_loss),
    ("Baseline: IBVS with a Broyden Jacobian (ours)", "baseline", baseline),
)
