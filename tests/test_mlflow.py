"""The MLflow UI's view of the smoke results: a real `mlflow server` on 127.0.0.1, queried over REST."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.parse
import urllib.request
from pathlib import Path

from tests.test_experiments_support import EXPERIMENTS

pytest_plugins = ["tests.test_experiments_support"]  # tiny_models, smoke_suite: one copy for every module


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Api:
    def __init__(self, base: str) -> None:
        self.base = base

    def get(self, path: str, **query) -> dict:
        url = f"{self.base}{path}?{urllib.parse.urlencode(query)}"
        with urllib.request.urlopen(url, timeout=20) as r:
            return json.loads(r.read())

    def post(self, path: str, body: dict) -> dict:
        req = urllib.request.Request(f"{self.base}{path}", json.dumps(body).encode(),
                                     {"Content-Type": "application/json"})
        with urllib.request.urlopen(req, timeout=20) as r:
            return json.loads(r.read())

    def raw(self, endpoint: str, **query) -> bytes:
        with urllib.request.urlopen(f"{self.base}{endpoint}?{urllib.parse.urlencode(query)}", timeout=20) as r:
            return r.read()


def test_mlflow_server_shows_runs_curves_and_artifacts(smoke_suite, tmp_path):
    port = _free_port()
    mlflow = Path(sys.executable).with_name("mlflow")
    cmd = [str(mlflow), "server", "--backend-store-uri", f"sqlite:///{smoke_suite['db']}", "--host", "127.0.0.1",
           "--port", str(port), "--workers", "1"]
    log = (tmp_path / "server.log").open("w")
    # like `make mlflow-ui`: no background job workers
    env = {**os.environ, "MLFLOW_TRACKING_URI": "", "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"}
    proc = subprocess.Popen(cmd, cwd=smoke_suite["root"], stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
                            env=env)
    api = Api(f"http://127.0.0.1:{port}")
    try:
        deadline = time.monotonic() + 90
        while True:
            assert proc.poll() is None, (tmp_path / "server.log").read_text()[-3000:]
            try:
                if api.raw("/health") == b"OK":
                    break
            except OSError:
                pass
            assert time.monotonic() < deadline, "mlflow server did not come up"
            time.sleep(0.5)

        experiments = {e["name"]: e["experiment_id"]
                       for e in api.get("/api/2.0/mlflow/experiments/search", max_results=100)["experiments"]}
        for exp in EXPERIMENTS:
            assert f"experiments/{exp}" in experiments
            metrics = json.loads((smoke_suite["experiments"] / exp / "metrics.json").read_text())
            runs = api.post("/api/2.0/mlflow/runs/search",
                            {"experiment_ids": [experiments[f"experiments/{exp}"]], "max_results": 500})["runs"]
            tags = [{t["key"]: t["value"] for t in r["data"].get("tags", [])} for r in runs]
            parents = [r for r, t in zip(runs, tags, strict=True) if t.get("level") == "experiment"]
            assert len(parents) == 1, exp
            parent_id = parents[0]["info"]["run_id"]
            children = [(r, t) for r, t in zip(runs, tags, strict=True) if t.get("mlflow.parentRunId") == parent_id]
            assert len(children) == metrics["runs_planned"], exp
            for _, t in children:
                assert t["exp"] == exp and {"N", "posture", "variant", "condition", "trial"} <= set(t)
        # one child in depth: the normalized-MSE history by step, its overlays; the parent's curves
        exp_id = experiments["experiments/structural"]
        runs = api.post("/api/2.0/mlflow/runs/search", {"experiment_ids": [exp_id], "max_results": 50})["runs"]
        child = next(r for r in runs if any(t["key"] == "mlflow.parentRunId" for t in r["data"]["tags"]))
        run_id = child["info"]["run_id"]
        assert {p["key"]: p["value"] for p in child["data"]["params"]}["frames_per_capture"] == "16"
        history = api.get("/api/2.0/mlflow/metrics/get-history", run_id=run_id, metric_key="nmse")["metrics"]
        assert sorted(m["step"] for m in history) == [0, 1, 2]
        assert next(m for m in history if m["step"] == 0)["value"] == 1.0
        files = {f["path"] for f in api.get("/api/2.0/mlflow/artifacts/list", run_id=run_id)["files"]}
        assert {"overlay_first.png", "overlay_final.png", "steps.csv", "summary.json"} <= files
        png = api.raw("/get-artifact", path="overlay_final.png", run_id=run_id)
        assert png[:8] == b"\x89PNG\r\n\x1a\n"
        parent = next(r for r in runs if any(t["key"] == "level" for t in r["data"]["tags"]))
        pid = parent["info"]["run_id"]
        assert {"metrics.json", "nmse.png", "steps.csv"} <= {
            f["path"] for f in api.get("/api/2.0/mlflow/artifacts/list", run_id=pid)["files"]}
        curve = api.get("/api/2.0/mlflow/metrics/get-history", run_id=pid, metric_key="paper/N2/nmse_mean")["metrics"]
        assert sorted(m["step"] for m in curve) == [0, 1, 2]
    finally:
        os.killpg(proc.pid, signal.SIGTERM)  # the server and its worker, which this test started
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)
        log.close()
