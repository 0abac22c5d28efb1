"""Benchmarks: each topic measures on this machine and writes reports/bench/<topic>.json."""

from __future__ import annotations

import json
import os
import platform
from pathlib import Path

from src.config import ROOT

BENCH_DIR = ROOT / "reports" / "bench"


def write_report(topic: str, figures: dict) -> Path:
    """Figures plus the machine they were measured on."""
    machine = {"cpus": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version()}
    path = BENCH_DIR / f"{topic}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({**figures, "machine": machine}, indent=2) + "\n")
    print(f"{path.relative_to(ROOT)}: {json.dumps(figures)}")
    return path
