"""Benchmarks: each topic measures on this machine and writes reports/bench/<topic>.json."""

from __future__ import annotations

import json
import os
import platform
from pathlib import Path

from src.config import ROOT

BENCH_DIR = ROOT / "reports" / "bench"


def write_report(topic: str, figures: dict, path: Path | None = None) -> Path:
    """Figures plus the machine they were measured on, in reports/bench/<topic>.json unless `path` says where."""
    machine = {"cpus": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version()}
    path = BENCH_DIR / f"{topic}.json" if path is None else Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({**figures, "machine": machine}, indent=2) + "\n")
    print(f"{path.relative_to(ROOT) if path.is_relative_to(ROOT) else path}: {json.dumps(figures)}")
    return path
