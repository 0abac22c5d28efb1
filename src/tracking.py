"""MLflow tracking that can never lose a result: reports are written first, tracking second.

The store is a local SQLite file (`mlflow.db` at the project root) unless MLFLOW_TRACKING_URI says
otherwise. Browse it with `make mlflow-ui` (binds to 127.0.0.1). A tracking failure is logged as a
warning and the stage goes on.
"""

from __future__ import annotations

import contextlib
import logging
import os
import time
from collections.abc import Iterator
from pathlib import Path

from src.config import ROOT

log = logging.getLogger(__name__)


def tracking_uri() -> str:
    return os.environ.get("MLFLOW_TRACKING_URI") or f"sqlite:///{ROOT / 'mlflow.db'}"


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
        exp = client.get_experiment_by_name(experiment)
        exp_id = exp.experiment_id if exp else client.create_experiment(experiment)
        all_tags = {"mlflow.runName": run_name, **(tags or {})}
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
