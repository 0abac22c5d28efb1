"""Run one experiment (conf/exp/<name>.yaml) on the rig in use and write everything as it happens.

For each module count N: the robot goes to each target posture (hidden voltages, nominal scene) and
the target image is captured, twice for the noise floor. Then for each condition (nominal, dimmer
light, payload, ...), posture, trial and controller variant: vent, start from `initial_volts`, run
`steps` control steps. The controller always gets the nominal target; a condition that changes only the
scene (light, an object in view, a transform of the feedback image) is scored against the target pose
captured again (twice) under it, so the metric measures the shape and not the scene (`scored_target`).
The image metric's floor under a condition (`condition_floor_nmse`) is that capture's noise, or under a
load the target's own voltages, captured once more after the run. One run = one
(variant, condition, N, posture, trial). Its steps go to disk as
they are produced, then its summary, then MLflow (a child of the experiment's run). A run that ends
on a module-count mismatch, an unusable target or non-finite predicted voltages is recorded as failed and
the experiment goes on; anything else (Ctrl-C, SIGTERM, a rig fault, a failed write) stops the experiment with
the rig vented, metrics.json saying where (`interrupted`) and one line in the log.

The output folder is the experiment's own (src/experiments/outputs.py): a folder holding anything a run did
not write is refused before any model loads, and only a run's own names inside it are ever replaced.
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from src.control import VisualController, build_controller
from src.core.labels import MUSCLES
from src.experiments import metrics as M
from src.experiments import plots
from src.experiments.conditions import NOMINAL, SIDE_CAMERA_RIGS, RigPool, with_side_view
from src.experiments.outputs import ExperimentOutputs
from src.experiments.plan import PlannedTarget, RunSpec, plan_targets, run_seed, scored_seed, target_seed
from src.experiments.single_run import execute_run, scored_target
from src.experiments.stops import ExperimentError, Progress, recording_stops
from src.experiments.targets import Target, capture_target
from src.experiments.track import NoTracking, track_experiment, track_run, tracking_run
from src.experiments.validate import validate
from src.rig import Rig, make_rig
from src.tracking import Run

log = logging.getLogger("experiment")

__all__ = ["ExperimentError", "experiment_metrics", "run_experiment", "validate"]


def experiment_metrics(cfg: dict, summaries: list[dict], planned: int, wall_s: float,
                       gains: dict[str, float]) -> dict:
    exp = cfg["exp"]
    noise = {f"n{s['n_modules']}_{s['posture']}": s["noise_floor_mse"] for s in summaries  # the nominal target's
             if s["noise_floor_mse"] is not None and s["condition"] == NOMINAL}
    compute: dict[str, list[float]] = {}
    for s in summaries:
        if s["compute_ms_mean"] is not None:
            compute.setdefault(str(s["n_modules"]), []).append(s["compute_ms_mean"])
    return {
        "experiment": exp["name"], "title": exp.get("title", exp["name"]), "rig": cfg["rig"]["kind"],
        "steps": cfg["steps"], "frames_per_capture": cfg["frames_per_capture"], "gains": gains,
        "perception": cfg["perception"] or {k: v.get("perception") for k, v in exp["variants"].items()},
        "variants": list(gains), "conditions": list(exp["conditions"]),  # variants: the ones that ran
        "module_counts": sorted({s["n_modules"] for s in summaries}) or exp["module_counts"],
        "postures": list(dict.fromkeys(s["posture"] for s in summaries)) or exp["postures"],
        "targets_by_n": {str(n): len({s["posture"] for s in summaries if s["n_modules"] == n})
                         for n in sorted({s["n_modules"] for s in summaries})},
        "mask_drop": exp["mask_drop"], "results": M.aggregate(summaries),
        "noise_floor_mse": noise,
        "runs_planned": planned, "runs_finished": sum(s["status"] == "finished" for s in summaries),
        "failed_runs": [{"run": s["run"], "error": s["error"]} for s in summaries if s["status"] != "finished"],
        # steps held on a module-count mismatch, in every run (a finished run may have held a step or two)
        "steps_skipped": sum(s["skipped_steps"] for s in summaries),
        "probe_captures": {s["series"]: s["probe_captures"] for s in summaries if s["probe_captures"]},
        "compute_ms_mean_by_n": {n: round(float(np.mean(v)), 1) for n, v in sorted(compute.items())},
        "wall_s": round(wall_s, 1),
    }


@dataclass
class Experiment:
    """An experiment under way: what it runs, where it writes, and what it has done so far."""

    cfg: dict
    controllers: dict[str, VisualController]
    targets: list[PlannedTarget]
    outputs: ExperimentOutputs
    pool: RigPool
    t_start: float = field(default_factory=time.perf_counter)
    summaries: list[dict] = field(default_factory=list)

    @property
    def planned(self) -> int:
        exp = self.cfg["exp"]
        return len(self.targets) * len(exp["conditions"]) * int(exp["trials"]) * len(self.controllers)

    @property
    def gains(self) -> dict[str, float]:
        """K in effect per variant (a learned variant: its checkpoint's)."""
        return {name: c.gain for name, c in self.controllers.items()}

    def metrics(self, summaries: list[dict] | None = None) -> dict:
        summaries = self.summaries if summaries is None else summaries
        return experiment_metrics(self.cfg, summaries, self.planned, time.perf_counter() - self.t_start, self.gains)


def build_controllers(cfg: dict) -> tuple[dict[str, VisualController], dict]:
    """The experiment's controllers (those `only_variants=[...]` names), and the config with a side camera where a
    two-view variant runs: every variant then sees the same rig."""
    exp, v_max = cfg["exp"], float(cfg["rig"]["v_max"])
    drop = MUSCLES.index(exp["mask_drop"]["channel"]) if exp["mask_drop"] else None
    cache: dict = {}
    chosen = cfg.get("only_variants") or list(exp["variants"])
    controllers = {name: build_controller(name, variant, models_dir=cfg["models_dir"], v_max=v_max,
                                          perception=cfg["perception"], drop_channel=drop, cache=cache,
                                          perception_chain=cfg["perception_chain"])
                   for name, variant in exp["variants"].items() if name in chosen}
    two_view = [name for name, c in controllers.items() if getattr(c.perception, "uses_side", False)]
    if two_view and cfg["rig"]["kind"] not in SIDE_CAMERA_RIGS and cfg.get("only_variants") is None:
        log.warning("rig=%s has one camera: leaving out the two-view variants %s (name only_variants=[...] to "
                    "choose)", cfg["rig"]["kind"], two_view)
        controllers = {name: c for name, c in controllers.items() if name not in two_view}
    elif two_view:
        cfg = with_side_view(cfg)  # named on one camera, with_side_view says why not
    return controllers, cfg


def run_experiment(cfg: dict, *, rig_factory: Callable[[dict, int], Rig] = make_rig,
                   raise_on_failure: bool = False) -> dict:
    """Run `cfg` (the composed conf/config.yaml as a dict); returns what metrics.json holds."""
    validate(cfg)
    exp = cfg["exp"]
    out = Path(cfg["out_dir"]) if cfg["out_dir"] is not None else Path("reports/experiments") / exp["name"]
    outputs = ExperimentOutputs(out)
    outputs.check_own()  # before any model loads: a refused folder costs nothing
    try:
        controllers, cfg = build_controllers(cfg)
        targets = plan_targets(cfg, controllers)
    except (KeyboardInterrupt, SystemExit):
        log.warning("interrupted before the first run: no rig opened, %s untouched", out)
        raise
    # every capture of the experiment averages frames; data capture builds its rigs from conf/rig alone (1 frame)
    pool = RigPool({**cfg["rig"], "frames_per_capture": cfg["frames_per_capture"]}, exp["conditions"], rig_factory)
    x = Experiment(cfg, controllers, targets, outputs, pool)
    # only now, with the whole configuration checked, do earlier results make way; metrics.json comes first
    outputs.reset(x.metrics([]))
    outputs.write_config(cfg)
    log.info("experiment %s: %d runs (%d targets x %d conditions x %d trials x %d variants), %d steps each, "
             "rig=%s -> %s", exp["name"], x.planned, len(targets), len(exp["conditions"]), int(exp["trials"]),
             len(controllers), cfg["steps"], cfg["rig"]["kind"], out)
    metrics = _run_tracked(x)
    failed = metrics["failed_runs"]
    log.info("experiment %s: %d/%d runs finished in %.0f s -> %s", exp["name"], metrics["runs_finished"], x.planned,
             metrics["wall_s"], out / "metrics.json")
    if failed:
        log.error("%d runs failed: %s", len(failed), "; ".join(f"{f['run']}: {f['error']}" for f in failed))
        if raise_on_failure:
            raise ExperimentError(f"{len(failed)} of {x.planned} runs failed (see {out / 'metrics.json'}); "
                                  f"first: {failed[0]['run']}: {failed[0]['error']}")
    return metrics


def _run_tracked(x: Experiment) -> dict:
    """Every run inside the experiment's MLflow run; a stop anywhere is recorded, rig vented first."""
    cfg, exp = x.cfg, x.cfg["exp"]
    tracking = bool(cfg["tracking"])
    progress = Progress(x.planned)
    progress.at("opening the MLflow run")
    stops = (progress, x.pool, x.outputs, x.metrics, x.summaries)
    with contextlib.ExitStack() as stack:
        with recording_stops(*stops):  # a stop while MLflow opens
            parent = stack.enter_context(tracking_run(tracking, f"experiments/{exp['name']}", exp["name"],
                                                      tags={"exp": exp["name"], "rig": cfg["rig"]["kind"],
                                                            "level": "experiment"}))
        # the stop is recorded (rig vented first) before MLflow closes its run: the later manager exits first
        stack.enter_context(recording_stops(*stops))
        parent.log_params({"steps": cfg["steps"], "module_counts": exp["module_counts"], "postures": exp["postures"],
                           "trials": exp["trials"], "conditions": exp["conditions"], "variants": exp["variants"],
                           "mask_drop": exp["mask_drop"], "perception": cfg["perception"], "seed": cfg["seed"],
                           "initial_volts": cfg["initial_volts"], "target": cfg["target"],
                           "frames_per_capture": cfg["frames_per_capture"], "gains": x.gains})
        try:
            for n in sorted({t[0] for t in x.targets}):
                _run_module_count(x, n, progress, parent, tracking)
        finally:
            x.pool.close()
        progress.at("writing the results")
        return _write_results(x, parent)


def _capture_targets(x: Experiment, n: int, progress: Progress) -> list[tuple[int, Target]]:
    """The N-module targets under the nominal set-up, each with its place in the plan (which seeds its streams)."""
    captured = []
    for p_index, (tn, posture, volts, frame) in enumerate(x.targets):
        if tn != n:
            continue
        progress.at(f"capturing target n{n}_{posture}")
        if frame is None:
            target = capture_target(x.pool.get(n, NOMINAL), posture, volts, target_seed(x.cfg["seed"], n, p_index))
        else:
            target = Target(posture, n, frame, None, None)
        x.outputs.write_target(n, posture, target.frame)
        captured.append((p_index, target))
    return captured


def _run_module_count(x: Experiment, n: int, progress: Progress, parent: Run | NoTracking, tracking: bool) -> None:
    """Every run on the N-module robot: per condition, target, trial and variant, each recorded as it ends."""
    cfg, exp = x.cfg, x.cfg["exp"]
    captured = _capture_targets(x, n, progress)
    seen: dict = {}  # target observations, per perception
    for c_index, condition in enumerate(exp["conditions"]):
        progress.at(f"setting up condition {condition} for N = {n}")
        rig = x.pool.get(n, condition)
        for p_index, target in captured:
            progress.at(f"capturing target n{n}_{target.posture} under {condition}")
            scored = scored_target(rig, cfg["rig"], exp["conditions"][condition] or {}, target,
                                   scored_seed(cfg["seed"], n, p_index, c_index))
            for trial in range(int(exp["trials"])):
                for variant, controller in x.controllers.items():
                    spec = RunSpec(variant, condition, n, target.posture, trial)
                    seed = run_seed(cfg["seed"], n, p_index, trial, c_index)
                    progress.running(spec, len(x.summaries) + 1)  # a stop records this run as interrupted
                    summary, rows = execute_run(spec, target, controller, rig, cfg, x.outputs, seed, seen, scored)
                    x.summaries.append(summary)
                    progress.at("recording a run")
                    _record_run(x, spec, summary, rows)
                    track_run(parent, tracking, exp["name"], summary, rows, x.outputs, cfg)


def _record_run(x: Experiment, spec: RunSpec, summary: dict, rows: list[dict]) -> None:
    log.info("[%d/%d] %s: nmse %s -> %s, tip error %s mm (%s, %.1f s)", len(x.summaries), x.planned, spec.run_id,
             rows[0]["nmse"] if rows else "-", summary["final_nmse"], summary["final_tip_error_mm"],
             summary["status"], summary["wall_s"])
    x.outputs.write_metrics(x.metrics())
    x.outputs.write_curves(M.mean_curves(x.summaries))


def _write_results(x: Experiment, parent: Run | NoTracking) -> dict:
    """metrics.json, the mean curves and their figure, all in MLflow too; returns the metrics."""
    exp = x.cfg["exp"]
    metrics = x.metrics()
    x.outputs.write_metrics(metrics)
    curves = M.mean_curves(x.summaries)
    x.outputs.write_curves(curves)
    figure = None
    if curves:
        figure = plots.plot_curves(x.outputs.root / "figures" / "nmse.png",
                                   {f"{s} N={n}": c for (s, n), c in curves.items()},
                                   f"{exp.get('title', exp['name'])} (rig={x.cfg['rig']['kind']})")
    track_experiment(parent, metrics, curves, x.outputs.root, figure)
    return metrics
