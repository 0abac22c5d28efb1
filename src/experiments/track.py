"""An experiment in MLflow: one parent run, one child run per run (src/tracking.py does the MLflow side)."""

from __future__ import annotations

import contextlib
from pathlib import Path

from src.experiments.outputs import ExperimentOutputs
from src.tracking import Run, mlflow_run


class NoTracking:
    """Stands in for an MLflow run when tracking=false."""

    run_id = None

    def log_params(self, params: dict) -> None: ...

    def log_metrics(self, metrics: dict, step: int | None = None) -> None: ...

    def log_history(self, records: list[dict]) -> None: ...

    def log_artifact(self, path: str | Path, artifact_path: str | None = None) -> None: ...

    def set_tags(self, tags: dict) -> None: ...


def tracking_run(enabled: bool, *args, **kwargs) -> contextlib.AbstractContextManager[Run | NoTracking]:
    return mlflow_run(*args, **kwargs) if enabled else contextlib.nullcontext(NoTracking())


def track_run(parent: Run | NoTracking, enabled: bool, exp_name: str, summary: dict, rows: list[dict],
               outputs: ExperimentOutputs, cfg: dict) -> None:
    spec_tags = {k: summary[k] for k in ("variant", "condition", "n_modules", "posture", "trial", "series")}
    tags = {"exp": exp_name, "N": summary["n_modules"], "status": summary["status"], **spec_tags}
    name = f"{summary['series']} N={summary['n_modules']} {summary['posture']} t{summary['trial']}"
    with tracking_run(enabled, f"experiments/{exp_name}", name, tags=tags, parent=parent) as run:
        run.log_params({**spec_tags, "steps": cfg["steps"], "rig": cfg["rig"]["kind"],
                        "frames_per_capture": cfg["frames_per_capture"],
                        "controller": cfg["exp"]["variants"][summary["variant"]],
                        "condition_config": cfg["exp"]["conditions"][summary["condition"]] or {}})
        keys = ("mse", "nmse", "backbone_error_mm", "tip_error_mm", "iou_mean", "skipped", "compute_ms")
        run.log_history([{"step": r["step"], **{k: r[k] for k in keys if isinstance(r[k], int | float)}}
                         for r in rows])
        finals = {k: summary[k] for k in ("final_nmse", "final_tip_error_mm", "final_backbone_error_mm",
                                          "final_iou_mean", "noise_floor_nmse", "condition_floor_nmse",
                                          "scene_change_nmse",
                                          "initial_mse")}
        run.log_metrics({k: v for k, v in finals.items() if v is not None}, step=summary["steps_done"])
        run_dir = outputs.run_dir(summary["run"])
        for name in ("overlay_first.png", "overlay_final.png", "steps.csv", "summary.json"):
            if (run_dir / name).exists():
                run.log_artifact(run_dir / name)


def track_experiment(parent: Run | NoTracking, metrics: dict, curves: dict, out: Path, figure: Path | None) -> None:
    finals = {}
    for series, by_n in metrics["results"].items():
        for n, r in by_n.items():
            for key in ("final_nmse_mean", "final_nmse_std", "final_tip_error_mm_mean", "steps_to_90pct"):
                if r[key] is not None:
                    finals[f"{series}/N{n}/{key}"] = r[key]
    parent.log_metrics(finals, step=metrics["steps"])
    parent.log_history([{"step": t, f"{s}/N{n}/nmse_mean": float(m)} for (s, n), c in curves.items()
                        for t, m in enumerate(c["mean"])])
    parent.set_tags({"runs_finished": metrics["runs_finished"], "runs_failed": len(metrics["failed_runs"])})
    for path in (out / "metrics.json", out / "steps.csv", figure):
        if path is not None and path.exists():
            parent.log_artifact(path)
