"""The MLflow UI's view of the smoke results: a real `mlflow server` on 127.0.0.1, queried over REST;
the experiment kind, the runs' provenance, the report on each parent run, and (with Chromium) the pages."""

from __future__ import annotations

import contextlib
import csv
import io
import json
import logging
import os
import re
import signal
import socket
import subprocess
import sys
import time
import urllib.parse
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml

from src import tracking
from src.config import ROOT
from src.tracking import EXPERIMENT_KIND_TAG, GIT_COMMIT_TAG, MODEL_MD5_PREFIX, MODEL_TRAINING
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


# --- experiment kind, provenance, the report on the parent runs -----------------------------------
@contextlib.contextmanager
def store(db: Path, cwd: Path) -> Iterator[None]:
    """Track into `db`, from `cwd` (a new store's artifacts go under ./mlruns)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{db}")
        mp.chdir(cwd)
        yield


def client_for(db: Path):
    from mlflow.tracking import MlflowClient

    return MlflowClient(f"sqlite:///{db}")


@pytest.fixture(scope="module")
def reported(smoke_suite, tmp_path_factory) -> dict:
    """The report stage over the smoke suite's experiments, logging to the suite's MLflow store."""
    from src.stages import report

    out = tmp_path_factory.mktemp("report")
    with store(smoke_suite["db"], smoke_suite["root"]):
        report.main(["--experiments", str(smoke_suite["experiments"]), "--out", str(out / "summary.md"),
                     "--figures", str(out / "figures"), "--capture", str(out / "none.json"),
                     "--learning", str(out / "none")])
    return {**smoke_suite, "summary": out / "summary.md", "figures": out / "figures"}


def test_every_experiment_is_created_as_model_training(smoke_suite):
    client = client_for(smoke_suite["db"])
    for exp in EXPERIMENTS:
        assert client.get_experiment_by_name(f"experiments/{exp}").tags[EXPERIMENT_KIND_TAG] == MODEL_TRAINING


def test_an_existing_experiment_without_a_kind_is_marked_and_another_kind_kept(tmp_path):
    from src.tracking_ui import mark_model_training

    db = tmp_path / "mlflow.db"
    client = client_for(db)
    with store(db, tmp_path):
        old = client.create_experiment("experiments/old")
        genai = client.create_experiment("chat", tags={EXPERIMENT_KIND_TAG: "genai_development"})
        client.create_experiment("learning")
        assert EXPERIMENT_KIND_TAG not in client.get_experiment(old).tags
        with tracking.mlflow_run("experiments/old", "a run") as run:
            assert run.run_id
        with tracking.mlflow_run("chat", "a run"):
            pass
        assert client.get_experiment(old).tags[EXPERIMENT_KIND_TAG] == MODEL_TRAINING
        assert client.get_experiment(genai).tags[EXPERIMENT_KIND_TAG] == "genai_development"
        assert mark_model_training(client) == 1  # `make mlflow-ui` marks the rest of an old store
        assert client.get_experiment_by_name("learning").tags[EXPERIMENT_KIND_TAG] == MODEL_TRAINING


def test_every_run_carries_the_git_commit_and_the_models_dvc_lock_hashes(smoke_suite):
    lock = yaml.safe_load((ROOT / "dvc.lock").read_text())["stages"]
    expected = {f"{MODEL_MD5_PREFIX}{o['path']}": o["md5"] for s in lock.values() for o in s.get("outs", [])
                if o["path"].startswith("models/") and o["path"].endswith(".pt")}
    assert {f"{MODEL_MD5_PREFIX}models/controller_paper.pt", f"{MODEL_MD5_PREFIX}models/controller_paper_noaug.pt"} \
        <= set(expected)
    commit = tracking.git_commit()
    client = client_for(smoke_suite["db"])
    exp = client.get_experiment_by_name("experiments/ablation")
    runs = client.search_runs([exp.experiment_id], max_results=500)
    assert len(runs) > 1
    for run in runs:
        tags = run.data.tags
        assert {k: v for k, v in tags.items() if k.startswith(MODEL_MD5_PREFIX)} == expected
        assert tags["mlflow.source.name"] and tags["mlflow.source.type"] == "LOCAL"  # the UI shows the commit there
        if commit is None:  # no git here: skipped, not failed
            assert GIT_COMMIT_TAG not in tags
        else:
            assert re.fullmatch(r"[0-9a-f]{40}", tags[GIT_COMMIT_TAG]) and tags[GIT_COMMIT_TAG] == commit


def test_provenance_without_git_or_dvc_lock_warns_and_the_run_goes_on(tmp_path, monkeypatch, caplog):
    caplog.set_level(logging.WARNING, "src.tracking")
    assert tracking.model_hashes(tmp_path / "dvc.lock") == {}
    assert "dvc.lock" in caplog.text
    assert tracking.git_commit.__wrapped__(tmp_path) is None  # outside any repository
    lock = tmp_path / "dvc.lock"
    lock.write_text(yaml.safe_dump({"schema": "2.0", "stages": {
        "evaluate": {"deps": [{"path": "models/a.pt", "md5": "old"}, {"path": "models/b.pt", "md5": "b1"},
                              {"path": "data/x.npz", "md5": "x"}]},
        "train": {"outs": [{"path": "models/a.pt", "md5": "new"}, {"path": "models/a.json", "md5": "j"}]}}}))
    assert tracking.model_hashes(lock) == {"models/a.pt": "new", "models/b.pt": "b1"}  # the producer's md5

    monkeypatch.setattr(tracking, "git_commit", lambda root=ROOT: None)
    monkeypatch.setattr(tracking, "dvc_lock_path", lambda: tmp_path / "missing" / "dvc.lock")
    db = tmp_path / "mlflow.db"
    with store(db, tmp_path), tracking.mlflow_run("experiments/x", "r") as run:
        run.set_tags({"k": "v"})
    tags = client_for(db).get_run(run.run_id).data.tags
    assert tags["k"] == "v" and GIT_COMMIT_TAG not in tags and not any(k.startswith(MODEL_MD5_PREFIX) for k in tags)


def _csv_rows(client, run_id: str, path: str, dst: Path) -> list[dict]:
    return list(csv.DictReader(io.StringIO(Path(client.download_artifacts(run_id, path, str(dst))).read_text())))


def test_the_ablation_parent_run_holds_its_figure_and_the_final_nmse_by_variant_and_n(reported, tmp_path):
    client = client_for(reported["db"])
    parent = tracking.parent_run(client, "ablation")
    assert parent is not None and parent.data.tags["level"] == "experiment"
    run_id = parent.info.run_id
    files = {f.path for f in client.list_artifacts(run_id)}
    assert (reported["figures"] / "ablation_final.png").is_file()
    assert {"ablation_final.png", tracking.FINAL_TABLE, tracking.FINAL_BY_N} <= files
    assert not {f for f in files if f.endswith(".png") and not f.startswith("ablation_") and f != "nmse.png"}

    results = json.loads((reported["experiments"] / "ablation" / "metrics.json").read_text())["results"]
    assert {"paper", "paper_noaug"} <= set(results)
    by_n = _csv_rows(client, run_id, tracking.FINAL_BY_N, tmp_path)
    assert [int(r["N"]) for r in by_n] == sorted({int(n) for r in results.values() for n in r})
    for row in by_n:
        for series in ("paper", "paper_noaug"):
            assert float(row[series]) == pytest.approx(results[series][row["N"]]["final_nmse_mean"])
    table = _csv_rows(client, run_id, tracking.FINAL_TABLE, tmp_path / "t")
    assert {(r["series"], r["N"]) for r in table} == {(s, n) for s, r in results.items() for n in r}
    row = next(r for r in table if r["series"] == "paper_noaug")
    assert float(row["final_tip_error_mm_mean"]) == pytest.approx(
        results["paper_noaug"][row["N"]]["final_tip_error_mm_mean"])
    n = int(by_n[0]["N"])
    history = client.get_metric_history(run_id, "final_nmse_by_N/paper_noaug")  # step = N
    assert [(m.step, m.value) for m in history] == [(n, pytest.approx(float(by_n[0]["paper_noaug"])))]
    assert "| N | `paper` | `paper_noaug` |" in parent.data.tags["mlflow.note.content"]


def test_each_parent_run_gets_the_figures_the_report_shows_for_it(reported):
    client = client_for(reported["db"])
    shown = set(re.findall(r"\(figures/([\w.-]+\.png)\)", reported["summary"].read_text()))
    assert shown
    logged = set()
    for exp in EXPERIMENTS:
        parent = tracking.parent_run(client, exp)
        files = {f.path for f in client.list_artifacts(parent.info.run_id) if f.path != "nmse.png"}
        pngs = {f for f in files if f.endswith(".png")}
        assert all(f.startswith(f"{exp}_") for f in pngs), (exp, pngs)
        assert {tracking.FINAL_TABLE, tracking.FINAL_BY_N} <= files
        logged |= pngs
    assert logged == shown


def test_a_tracking_failure_after_the_report_only_warns(reported, monkeypatch, caplog):
    caplog.set_level(logging.WARNING, "src.tracking")
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "sqlite:////proc/no/such/mlflow.db")
    text = reported["summary"].read_text()
    assert tracking.log_report(reported["experiments"], text, reported["summary"], reported["figures"]) == 0
    assert "MLflow" in caplog.text and reported["summary"].read_text() == text


def test_the_ui_addresses_open_each_experiment_in_model_training_mode(reported, capsys):
    from src.tracking_ui import print_urls

    print_urls(reported["db"], "http://127.0.0.1:5000")
    out = capsys.readouterr().out
    exp_id = client_for(reported["db"]).get_experiment_by_name("experiments/ablation").experiment_id
    assert "http://127.0.0.1:5000/#/experiments?workflowType=machine_learning" in out
    assert f"http://127.0.0.1:5000/#/experiments/{exp_id}/runs?workflowType=machine_learning" in out


# --- in a browser: skipped without Chromium (CI has none) -----------------------------------------
def test_the_ablation_opens_on_its_runs_and_its_parent_run_on_the_report(reported):
    from src import tracking_ui as ui

    if ui.chromium() is None:
        pytest.skip("no chromium on PATH")
    client = client_for(reported["db"])
    exp_id = client.get_experiment_by_name("experiments/ablation").experiment_id
    parent = tracking.parent_run(client, "ablation").info.run_id
    with ui.serve(reported["db"]) as base:
        runs = ui.page_html(ui.runs_url(base, exp_id))
        artifacts = ui.page_html(ui.artifact_url(base, exp_id, parent, "ablation_final.png"))
    assert "Send your first trace" not in runs and "Run Name" in runs and "matching runs" in runs
    assert "Send your first trace" not in artifacts
    assert {"ablation_final.png", tracking.FINAL_TABLE, tracking.FINAL_BY_N} <= set(
        re.findall(r"[\w.-]+\.(?:png|csv)", artifacts))
