"""MLflow tracking that can never lose a result: reports are written first, tracking second.

The store is a local SQLite file (`mlflow.db` at the project root) unless MLFLOW_TRACKING_URI says
otherwise. Browse it with `make mlflow-ui` (binds to 127.0.0.1; it prints each experiment's runs page).
A tracking failure is logged as a warning and the stage goes on.

Every experiment is marked as model training (`mlflow.experimentKind`), every run carries the git
commit and the dvc.lock md5 of every model, and the report stage puts its figures and per-N tables on
each experiment's parent run (`log_report`).
"""

from __future__ import annotations

import contextlib
import csv
import functools
import io
import json
import logging
import os
import re
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path, PurePosixPath

from src.config import ROOT

log = logging.getLogger(__name__)


# MLflow's experiment kind; "custom_model_development" is what its UI calls "Machine learning"
EXPERIMENT_KIND_TAG = "mlflow.experimentKind"
MODEL_TRAINING = "custom_model_development"
GIT_COMMIT_TAG = "mlflow.source.git.commit"
MODEL_MD5_PREFIX = "dvc.md5."  # + a model's path in dvc.lock, e.g. dvc.md5.models/controller_paper.pt
EXPERIMENT_PREFIX = "experiments/"  # the runner's experiments: experiments/<name>


def tracking_uri() -> str:
    return os.environ.get("MLFLOW_TRACKING_URI") or f"sqlite:///{ROOT / 'mlflow.db'}"


# --- provenance: which code and which models a run used --------------------------------------------
@functools.lru_cache(maxsize=4)
def git_commit(root: Path = ROOT) -> str | None:
    """HEAD of the repository holding `root`, or None (warned once) without git or a repository."""
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError) as e:
        log.warning("no git commit for MLflow runs: %s", e)
        return None
    if out.returncode != 0:
        log.warning("no git commit for MLflow runs: %s", out.stderr.strip() or f"git exited {out.returncode}")
        return None
    return out.stdout.strip()


def dvc_lock_path() -> Path:
    """DVC runs a stage in the folder of dvc.yaml (the smoke workspace, say); elsewhere the project's lock."""
    here = Path.cwd() / "dvc.lock"
    return here if here.is_file() else ROOT / "dvc.lock"


def model_hashes(lock: Path | None = None) -> dict[str, str]:
    """{models/<name>.pt: md5} from dvc.lock, each from the stage that produces the model; {} without a lock."""
    lock = lock or dvc_lock_path()
    try:
        return _model_hashes(lock, lock.stat().st_mtime_ns)
    except OSError as e:
        _warn_once(f"no dvc.lock model hashes for MLflow runs: {e}")
        return {}


@functools.lru_cache(maxsize=8)
def _model_hashes(lock: Path, _mtime_ns: int) -> dict[str, str]:
    import yaml

    try:
        stages = (yaml.safe_load(lock.read_text()) or {}).get("stages") or {}
    except (OSError, yaml.YAMLError) as e:
        log.warning("no dvc.lock model hashes for MLflow runs (%s): %s", lock, e)
        return {}
    produced, consumed = {}, {}
    for stage in stages.values():
        for kind, found in (("outs", produced), ("deps", consumed)):
            for entry in stage.get(kind) or []:
                path = PurePosixPath(str(entry.get("path", "")))
                if path.parent.as_posix() == "models" and path.suffix == ".pt" and entry.get("md5"):
                    found.setdefault(path.as_posix(), str(entry["md5"]))
    return dict(sorted({**consumed, **produced}.items()))  # a producer's md5 is the model's own


@functools.lru_cache(maxsize=16)
def _warn_once(message: str) -> None:
    log.warning(message)


def entry_point() -> str:
    """The program that runs, relative to the project (`src/stages/evaluate.py`): the run's source in the UI."""
    script = Path(sys.argv[0] if sys.argv and sys.argv[0] else "python").resolve()
    return script.relative_to(ROOT).as_posix() if script.is_relative_to(ROOT) else script.name


def provenance_tags() -> dict[str, str]:
    """The run's code (entry point, git commit) and models (dvc.lock md5 per models/*.pt); unknowns left out."""
    try:
        tags = {f"{MODEL_MD5_PREFIX}{path}": md5 for path, md5 in model_hashes().items()}
    except Exception as e:  # a malformed lock costs the hashes, not the run
        _warn_once(f"no dvc.lock model hashes for MLflow runs: {e!r}")
        tags = {}
    tags |= {"mlflow.source.name": entry_point(), "mlflow.source.type": "LOCAL"}
    commit = git_commit()
    if commit:
        tags[GIT_COMMIT_TAG] = commit
    return tags


def mark_model_training(client, exp) -> bool:
    """Tag an existing experiment that has no kind as model training (another kind is left alone)."""
    if EXPERIMENT_KIND_TAG in (exp.tags or {}):
        return False
    client.set_experiment_tag(exp.experiment_id, EXPERIMENT_KIND_TAG, MODEL_TRAINING)
    return True


def ensure_experiment(client, name: str) -> str:
    """The experiment's id, created marked as model training, or marked now if it lacks a kind."""
    exp = client.get_experiment_by_name(name)
    if exp is None:
        return client.create_experiment(name, tags={EXPERIMENT_KIND_TAG: MODEL_TRAINING})
    mark_model_training(client, exp)
    return exp.experiment_id


class Run:
    """A thin handle on one MLflow run; every call swallows tracking errors after logging them."""

    def __init__(self, client, run_id: str | None) -> None:
        self.client, self.run_id = client, run_id

    def _safe(self, method: str, *args, **kwargs) -> None:
        if self.run_id is None or self.client is None:
            return  # tracking unavailable: results are in reports/ already
        try:
            getattr(self.client, method)(self.run_id, *args, **kwargs)
        except Exception as e:  # tracking must not break a stage whose results are already on disk
            log.warning("MLflow %s failed: %s", method, e)

    def log_params(self, params: dict) -> None:
        from mlflow.entities import Param

        flat = [Param(k, str(v)[:6000]) for k, v in _flatten(params).items()]
        for i in range(0, len(flat), 100):
            self._safe("log_batch", params=flat[i:i + 100])

    def log_metrics(self, metrics: dict, step: int | None = None) -> None:
        self.log_history([{**metrics, "step": step or 0}])

    def log_history(self, records: list[dict], step_key: str = "step") -> None:
        """Metric histories: one record per step, every numeric field a metric."""
        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        metrics = [Metric(k, float(v), now, int(r.get(step_key, 0)))
                   for r in records for k, v in r.items() if k != step_key and isinstance(v, int | float)]
        for i in range(0, len(metrics), 1000):
            self._safe("log_batch", metrics=metrics[i:i + 1000])

    def log_artifact(self, path: str | Path, artifact_path: str | None = None) -> None:
        self._safe("log_artifact", str(path), artifact_path)

    def set_tags(self, tags: dict) -> None:
        for k, v in tags.items():
            self._safe("set_tag", k, str(v))


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, f"{key}."))
        else:
            out[key] = v
    return out


@contextlib.contextmanager
def mlflow_run(experiment: str, run_name: str, tags: dict | None = None,
               parent: Run | None = None) -> Iterator[Run]:
    """Start a run (a child run when `parent` is given) and end it, FAILED on an exception."""
    client, run_id = None, None
    try:
        from mlflow.tracking import MlflowClient

        client = MlflowClient(tracking_uri())
        exp_id = ensure_experiment(client, experiment)
        all_tags = {"mlflow.runName": run_name, **provenance_tags(), **(tags or {})}
        if parent is not None and parent.run_id:
            all_tags["mlflow.parentRunId"] = parent.run_id
        run_id = client.create_run(exp_id, tags={k: str(v) for k, v in all_tags.items()}).info.run_id
    except Exception as e:
        log.warning("MLflow unavailable (%s); results are in reports/ only", e)
    run = Run(client, run_id)
    status = "FINISHED"
    try:
        yield run
    except BaseException:
        status = "FAILED"
        raise
    finally:
        if run_id is not None:
            with contextlib.suppress(Exception):
                client.set_terminated(run_id, status)


# --- the report on each experiment's parent run ----------------------------------------------------
FINAL_TABLE = "final_nmse_table.csv"  # one row per series and N: every final figure of metrics.json
FINAL_BY_N = "final_nmse_by_n.csv"  # N down, series across: the ablation's comparison in one table
_FINAL_KEYS = ("runs", "final_nmse_mean", "final_nmse_std", "final_tip_error_mm_mean", "final_tip_error_mm_std",
               "final_iou_mean", "steps_to_90pct", "noise_floor_nmse_mean")
_IMAGE_LINK = re.compile(r"!\[[^\]]*\]\(([^)\s]+\.png)\)")


def final_rows(metrics: dict) -> list[dict]:
    """metrics.json's results as rows: series, N and the final figures of each."""
    return [{"series": series, "N": int(n), **{k: r.get(k) for k in _FINAL_KEYS}}
            for series, by_n in metrics.get("results", {}).items()
            for n, r in sorted(by_n.items(), key=lambda item: int(item[0]))]


def _csv(rows: list[dict], columns: list[str]) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, columns, lineterminator="\n")
    writer.writeheader()
    writer.writerows({c: "" if r.get(c) is None else r[c] for c in columns} for r in rows)
    return buf.getvalue()


def by_n(rows: list[dict]) -> list[dict]:
    """Final normalized MSE (mean over postures or trials), one row per N, one column per series."""
    table: dict[int, dict] = {}
    for r in rows:
        table.setdefault(r["N"], {"N": r["N"]})[r["series"]] = r["final_nmse_mean"]
    return [table[n] for n in sorted(table)]


def _note(metrics: dict, rows: list[dict], figures: list[Path]) -> str:
    """The parent run's description (its overview page): final nMSE by N, and the report's figures."""
    series = list(dict.fromkeys(r["series"] for r in rows))
    cells = {(r["series"], r["N"]): r for r in rows}

    def cell(s: str, n: int) -> str:
        r = cells.get((s, n))
        if r is None or r["final_nmse_mean"] is None:
            return "–"
        std = f" ± {r['final_nmse_std']:.3f}" if r["final_nmse_std"] is not None else ""
        return f"{r['final_nmse_mean']:.3f}{std}"

    lines = [f"**{metrics.get('title', metrics.get('experiment', ''))}**: final normalized MSE "
             f"(mean ± std), {metrics.get('runs_finished')}/{metrics.get('runs_planned')} runs finished.", "",
             "| N | " + " | ".join(f"`{s}`" for s in series) + " |", "|---" * (len(series) + 1) + "|"]
    lines += [f"| {n} | " + " | ".join(cell(s, n) for s in series) + " |" for n in sorted({r["N"] for r in rows})]
    lines += ["", f"Artifacts: {FINAL_TABLE}, {FINAL_BY_N}" + "".join(f", {f.name}" for f in figures) + "."]
    return "\n".join(lines)


def report_figures(markdown: str, md_dir: Path, figures_dir: Path, experiments: list[str]) -> dict[str, list[Path]]:
    """The figures the report shows, by experiment: <exp>_*.png under figures_dir, the longest name winning."""
    out: dict[str, list[Path]] = {e: [] for e in experiments}
    root = figures_dir.resolve()
    for link in dict.fromkeys(_IMAGE_LINK.findall(markdown)):
        path = (md_dir / link).resolve()
        if path.parent != root or not path.is_file():
            continue
        owners = [e for e in experiments if path.stem.startswith(f"{e}_")]
        if owners:
            out[max(owners, key=len)].append(path)
    return out


def parent_run(client, experiment: str):
    """The experiment's most recent parent run (tag level=experiment, no parent), or None."""
    exp = client.get_experiment_by_name(f"{EXPERIMENT_PREFIX}{experiment}")
    if exp is None:
        return None
    runs = client.search_runs([exp.experiment_id], filter_string="tags.level = 'experiment'",
                              order_by=["attributes.start_time DESC"], max_results=20)
    return next((r for r in runs if "mlflow.parentRunId" not in r.data.tags), None)


def log_report(exp_root: Path, markdown: str, md_path: Path, figures_dir: Path) -> int:
    """Put the report on each experiment's parent run: its figures, final tables, per-N metrics and a note.

    Called after the report is written; a tracking failure only warns. Returns the number of runs logged to.
    """
    try:
        from mlflow.entities import Metric
        from mlflow.tracking import MlflowClient

        client = MlflowClient(tracking_uri())
        metrics = {}
        for path in sorted(Path(exp_root).glob("*/metrics.json")):
            m = json.loads(path.read_text())
            metrics[m.get("experiment") or path.parent.name] = m
    except Exception as e:  # the report is on disk already
        log.warning("MLflow unavailable (%s); the report is in %s only", e, md_path)
        return 0
    figures = report_figures(markdown, Path(md_path).parent, Path(figures_dir), list(metrics))
    logged = 0
    for name, m in metrics.items():
        try:
            run = parent_run(client, name)
            if run is None:
                log.info("MLflow: no parent run for experiments/%s; its report stays in %s", name, md_path)
                continue
            finished = run.data.tags.get("runs_finished")
            if finished is not None and finished != str(m.get("runs_finished")):
                # a newer evaluation ran untracked: these figures are not that run's
                log.warning("MLflow: experiments/%s's latest parent run %s finished %s runs, metrics.json %s; "
                            "not logging the report to it", name, run.info.run_id, finished, m.get("runs_finished"))
                continue
            ensure_experiment(client, f"{EXPERIMENT_PREFIX}{name}")
            run_id, rows = run.info.run_id, final_rows(m)
            for fig in figures[name]:
                client.log_artifact(run_id, str(fig))
            client.log_text(run_id, _csv(rows, ["series", "N", *_FINAL_KEYS]), FINAL_TABLE)
            series = list(dict.fromkeys(r["series"] for r in rows))
            client.log_text(run_id, _csv(by_n(rows), ["N", *series]), FINAL_BY_N)
            now = int(time.time() * 1000)
            # step = N, so MLflow's chart of a series is its final error against the module count
            client.log_batch(run_id, metrics=[Metric(f"final_nmse_by_N/{r['series']}", float(r["final_nmse_mean"]),
                                                     now, r["N"]) for r in rows if r["final_nmse_mean"] is not None])
            client.set_tag(run_id, "mlflow.note.content", _note(m, rows, figures[name]))
            logged += 1
        except Exception as e:  # one experiment's tracking must not stop the others'
            log.warning("MLflow: logging the report to experiments/%s failed: %s", name, e)
    return logged
