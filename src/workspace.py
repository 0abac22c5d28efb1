"""A scratch workspace for the pipeline: a copy of src/, conf/ and dvc.yaml, and the params of one profile.

`make smoke` runs the smoke profile in one (src/smoke.py), the rebuild benchmark the default profile from nothing
(src/bench/pipeline.py); the project's own data/ and models/ are never touched.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import yaml

from src.config import ROOT, with_profile

STAGE_LINE = re.compile(r"^Running stage '([^']+)':")


def prepare(workspace: str | Path, profile: str = "smoke") -> Path:
    """The workspace, its code and conf/ refreshed; params.yaml is the project's, with params.<profile>.yaml merged
    over it unless the profile is `default`."""
    ws = Path(workspace).resolve()
    ws.mkdir(parents=True, exist_ok=True)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for name in ("src", "conf"):
        shutil.rmtree(ws / name, ignore_errors=True)
        shutil.copytree(ROOT / name, ws / name, ignore=ignore)
    shutil.copy2(ROOT / "dvc.yaml", ws / "dvc.yaml")
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    if profile != "default":
        where = f"params.{profile}.yaml"
        params = with_profile(params, yaml.safe_load((ROOT / where).read_text()), profile, where)
    (ws / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    if not (ws / ".dvc").exists():
        subprocess.run([sys.executable, "-m", "dvc", "init", "--no-scm", "-q"], cwd=ws, check=True)
    return ws


def dvc_env() -> dict[str, str]:
    """The environment a stage runs in: this interpreter's folder first on PATH, so `python` in a stage's cmd is
    the one running DVC."""
    return {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"}


def repro(workspace: str | Path, targets: list[str] | tuple[str, ...] = (),
          on_stage: Callable[[dict[str, float]], None] | None = None) -> dict[str, float]:
    """`dvc repro` in the workspace, its output passed through; the seconds of every stage that ran, from one
    "Running stage" line of DVC's to the next (hashing and caching included). `on_stage` gets the figures each
    time a stage ends, so a killed rebuild still leaves what it measured."""
    proc = subprocess.Popen([sys.executable, "-m", "dvc", "repro", *targets], cwd=workspace, env=dvc_env(),
                            stdout=subprocess.PIPE, text=True, bufsize=1)
    seconds: dict[str, float] = {}
    stage, started = None, time.monotonic()

    def close(now: float) -> None:
        if stage is not None:
            seconds[stage] = round(now - started, 1)
            if on_stage is not None:
                on_stage(dict(seconds))

    for line in proc.stdout:
        sys.stdout.write(line)
        match = STAGE_LINE.match(line)
        if match:
            now = time.monotonic()
            close(now)
            stage, started = match.group(1), now
    if proc.wait() == 0:
        close(time.monotonic())
    else:
        raise subprocess.CalledProcessError(proc.returncode, proc.args)
    return seconds
