"""The MLflow UI's addresses for this project's experiments, and a headless-browser check of what it shows.

    python -m src.tracking_ui urls [--store mlflow.db] [--port 5000]
        each experiment's runs page (what `make mlflow-ui` prints before it serves); marks untagged
        experiments as model training first
    python -m src.tracking_ui screenshot --store .smoke/mlflow.db --exp ablation --out-dir reports/mlflow
        serves the store on 127.0.0.1 (a free port), has headless Chromium photograph the experiment's
        runs table, its charts, its parent run's report figure and overview, then stops the server

MLflow 3.18's UI opens an experiment in GenAI mode (traces onboarding) unless the address says
`workflowType=machine_learning` or the browser remembers a click on "Model training": the experiment's
`mlflow.experimentKind` tag alone does not decide it. So every address printed here carries it.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

from src import tracking
from src.config import ROOT
from src.tracking import EXPERIMENT_PREFIX, parent_run

ML_MODE = "workflowType=machine_learning"  # the UI's "Model training" switch, as a query parameter
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--hide-scrollbars", "--window-size=1600,1000", "--virtual-time-budget=30000")  # charts load late


def store_uri(store: str | Path) -> str:
    """A tracking URI for a SQLite file (or any URI, unchanged)."""
    s = str(store)
    return s if "://" in s else f"sqlite:///{Path(s).resolve()}"


def experiments_url(base: str) -> str:
    return f"{base}/#/experiments?{ML_MODE}"


def runs_url(base: str, experiment_id: str, charts: bool = False) -> str:
    """An experiment's runs table (or its charts of every run's metrics), in model-training mode."""
    return f"{base}/#/experiments/{experiment_id}/runs?{ML_MODE}" + ("&compareRunsMode=CHART" if charts else "")


def run_url(base: str, experiment_id: str, run_id: str) -> str:
    """A run's overview: its tags (models' md5, git commit via its source) and its description."""
    return f"{base}/#/experiments/{experiment_id}/runs/{run_id}/overview?{ML_MODE}"


def artifact_url(base: str, experiment_id: str, run_id: str, path: str = "") -> str:
    return f"{base}/#/experiments/{experiment_id}/runs/{run_id}/artifactPath/{path}?{ML_MODE}"


def project_experiments(client) -> list:
    """The project's experiments (the runner's experiments/*, then learning, segmenters...), by name."""
    exps = client.search_experiments(max_results=1000)
    return sorted((e for e in exps if e.name != "Default"),
                  key=lambda e: (not e.name.startswith(EXPERIMENT_PREFIX), e.name))


def mark_model_training(client) -> int:
    """Tag every project experiment that has no kind as model training; the number tagged."""
    return sum(tracking.mark_model_training(client, e) for e in project_experiments(client))


def print_urls(store: str | Path, base: str) -> None:
    """The experiments page and each experiment's runs page; never fails (the UI serves regardless)."""
    print(f"MLflow UI: {experiments_url(base)}")
    path = Path(str(store))
    if "://" not in str(store) and not path.is_file():
        print(f"  ({path} does not exist yet: run the pipeline first)")
        return
    try:
        from mlflow.tracking import MlflowClient

        client = MlflowClient(store_uri(store))
        mark_model_training(client)
        for e in project_experiments(client):
            print(f"  {e.name:<28} {runs_url(base, e.experiment_id)}")
    except Exception as e:  # the addresses are a convenience; serving must go on
        print(f"  (could not list experiments: {e})")
    print('  (or press "Model training" at the top of the side bar once: the browser remembers it)')


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def serve(store: str | Path, port: int | None = None, log_path: Path | None = None,
          timeout_s: float = 120) -> Iterator[str]:
    """`mlflow ui` on 127.0.0.1 for the duration (its whole process group stopped after); yields its base URL."""
    port = port or free_port()
    mlflow = Path(sys.executable).with_name("mlflow")
    cmd = [str(mlflow) if mlflow.exists() else "mlflow", "ui", "--backend-store-uri", store_uri(store),
           "--host", "127.0.0.1", "--port", str(port), "--workers", "1"]
    env = {**os.environ, "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"}  # like `make mlflow-ui`
    env.pop("MLFLOW_TRACKING_URI", None)
    with contextlib.ExitStack() as stack:
        log = stack.enter_context(open(log_path, "w")) if log_path else subprocess.DEVNULL
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True)
        base = f"http://127.0.0.1:{port}"
        try:
            deadline = time.monotonic() + timeout_s
            while True:
                if proc.poll() is not None:
                    see = f"; see {log_path}" if log_path else ""
                    raise RuntimeError(f"mlflow ui exited {proc.returncode}{see}")
                with contextlib.suppress(OSError):
                    with urllib.request.urlopen(f"{base}/health", timeout=5) as r:
                        if r.read() == b"OK":
                            break
                if time.monotonic() > deadline:
                    raise TimeoutError(f"mlflow ui did not answer on {base} in {timeout_s:.0f} s")
                time.sleep(0.5)
            yield base
        finally:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGTERM)  # the server and its workers: this group only
            try:
                proc.wait(20)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(10)


def chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable"):
        if path := shutil.which(name):
            return path
    return None


def _headless(url: str, action: str, browser: str | None, timeout_s: float) -> str:
    """Headless Chromium on `url` with a fresh profile (no remembered UI mode), doing `action`; its stdout."""
    browser = browser or chromium()
    if browser is None:
        raise FileNotFoundError("no chromium on PATH (Debian: apt-get install chromium)")
    with tempfile.TemporaryDirectory(prefix="chromium-") as profile:
        done = subprocess.run([browser, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", action, url],
                              capture_output=True, text=True, timeout=timeout_s, check=True)
    return done.stdout


def screenshot(url: str, out: Path, browser: str | None = None, timeout_s: float = 120) -> Path:
    """A PNG of `url` as headless Chromium renders it."""
    out.parent.mkdir(parents=True, exist_ok=True)
    _headless(url, f"--screenshot={out.resolve()}", browser, timeout_s)
    if not out.is_file():
        raise RuntimeError(f"chromium wrote no screenshot of {url}")
    return out


def page_html(url: str, browser: str | None = None, timeout_s: float = 120) -> str:
    """The page's DOM after headless Chromium ran its scripts: what a screenshot shows, as text to check."""
    return _headless(url, "--dump-dom", browser, timeout_s)


def experiment_screenshots(store: str | Path, experiment: str, out_dir: Path,
                           figure: str | None = None) -> dict[str, Path]:
    """Runs table, charts, the parent run's report figure (its first unless `figure`) and overview, as PNGs."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient(store_uri(store))
    exp = client.get_experiment_by_name(f"{EXPERIMENT_PREFIX}{experiment}")
    if exp is None:
        raise LookupError(f"no experiment {EXPERIMENT_PREFIX}{experiment} in {store}")
    parent = parent_run(client, experiment)
    if figure is None and parent is not None:
        figure = next((f.path for f in client.list_artifacts(parent.info.run_id)
                       if f.path.startswith(f"{experiment}_") and f.path.endswith(".png")), "")
    shots = {}
    out_dir.mkdir(parents=True, exist_ok=True)
    with serve(store, log_path=out_dir / f".{experiment}_server.log") as base:
        shots["runs"] = screenshot(runs_url(base, exp.experiment_id), out_dir / f"{experiment}_runs.png")
        shots["charts"] = screenshot(runs_url(base, exp.experiment_id, charts=True),
                                     out_dir / f"{experiment}_charts.png")
        if parent is not None:
            run_id = parent.info.run_id
            shots["parent"] = screenshot(artifact_url(base, exp.experiment_id, run_id, figure or ""),
                                         out_dir / f"{experiment}_parent_artifacts.png")
            shots["overview"] = screenshot(run_url(base, exp.experiment_id, run_id),
                                           out_dir / f"{experiment}_parent_overview.png")
    (out_dir / f".{experiment}_server.log").unlink(missing_ok=True)
    return shots


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    urls = sub.add_parser("urls", help="print each experiment's runs page")
    urls.add_argument("--store", default=str(ROOT / "mlflow.db"), help="SQLite file or tracking URI")
    urls.add_argument("--port", type=int, default=5000)
    shot = sub.add_parser("screenshot", help="photograph an experiment's pages with headless Chromium")
    shot.add_argument("--store", default=str(ROOT / "mlflow.db"), help="SQLite file or tracking URI")
    shot.add_argument("--exp", default="ablation", help="experiment name (experiments/<exp>)")
    shot.add_argument("--out-dir", default=str(ROOT / "reports" / "mlflow"))
    shot.add_argument("--figure", help="the parent run's artifact to open (default: its first <exp>_*.png)")
    args = ap.parse_args(argv)
    if args.cmd == "urls":
        print_urls(args.store, f"http://127.0.0.1:{args.port}")
    else:
        for page, path in experiment_screenshots(args.store, args.exp, Path(args.out_dir), args.figure).items():
            print(f"{page}: {path}")


if __name__ == "__main__":
    main()
