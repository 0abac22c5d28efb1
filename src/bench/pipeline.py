"""A bare rebuild: `dvc repro` from nothing in a scratch workspace, timed per stage (target: 3600 s in all).

    python -m src.bench pipeline                         # the default profile, about as long as it reports
    python -m src.bench.pipeline --profile smoke --dir /tmp/bench_smoke   # the same measurement on the tiny profile

reports/bench/pipeline.json is rewritten as each stage ends, so a stopped rebuild keeps what it measured
(`complete: false`). The workspace is emptied first: every stage runs, nothing comes from a cache.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

from src import workspace
from src.bench import write_report

TARGET_S, FLOOR_S = 3600, 7200


def device() -> str:
    import torch

    return torch.cuda.get_device_name(0) if torch.cuda.is_available() else "cpu"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--profile", default="default", help="default (the benchmark) or smoke (a pilot)")
    ap.add_argument("--dir", default=None, help="scratch workspace, emptied first (default: a temporary folder)")
    args = ap.parse_args(argv)
    ws = Path(args.dir or tempfile.mkdtemp(prefix="bench_pipeline_"))
    shutil.rmtree(ws, ignore_errors=True)  # bare: no products, no DVC cache
    ws = workspace.prepare(ws, args.profile)
    t0, base = time.monotonic(), {"profile": args.profile, "device": device(), "target_total_s": TARGET_S,
                                  "floor_total_s": FLOOR_S, "workspace": str(ws)}

    def record(stages: dict[str, float], complete: bool = False) -> None:
        write_report("pipeline", {**base, "complete": complete, "total_s": round(time.monotonic() - t0, 1),
                                  "stages_s": stages})

    record(workspace.repro(ws, on_stage=record), complete=True)


if __name__ == "__main__":
    main()
