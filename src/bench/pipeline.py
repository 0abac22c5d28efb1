"""A bare rebuild: `dvc repro` from nothing in a scratch workspace, timed per stage (target: 3600 s in all).

    python -m src.bench pipeline                         # the default profile, about as long as it reports
    python -m src.bench.pipeline --profile smoke --dir /tmp/bench_smoke   # the same measurement on the tiny profile
    python -m src.bench.pipeline --dir /work/rebuild --resume            # go on with a rebuild that was stopped

reports/bench/pipeline.json is rewritten as each stage ends, so a stopped rebuild keeps what it measured
(`complete: false`). The workspace is emptied first: every stage runs, nothing comes from a cache. With
`--resume` the workspace keeps its products and the report its stage seconds: DVC runs only what is missing or
stale, and a stage that runs again is timed again. `total_s` is then the sum of the stages' seconds, what one
uninterrupted rebuild would take, and `sittings_s` the wall time of each sitting. `--targets` rebuilds only those
stages and what they need (a pilot); the report then stays `complete: false`.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path

from src import workspace
from src.bench import BENCH_DIR, write_report

TARGET_S, FLOOR_S = 3600, 7200
REPORT = BENCH_DIR / "pipeline.json"


def device() -> str:
    import torch

    return torch.cuda.get_device_name(0) if torch.cuda.is_available() else "cpu"


def earlier_sittings(ws: Path, profile: str, report: Path = REPORT) -> tuple[dict[str, float], list[float]]:
    """Stage seconds and sitting wall times of the stopped rebuild in `ws`, from its report; refused (naming the
    file and field) when the report is of another workspace or profile, so two rebuilds never mix."""
    if not report.exists():
        raise SystemExit(f"--resume: {report} does not exist; start the rebuild without --resume")
    old = json.loads(report.read_text())
    for key, want in (("workspace", str(ws)), ("profile", profile)):
        if old.get(key) != want:
            raise SystemExit(f"--resume: {report} field {key!r} is {old.get(key)!r}, not {want!r}")
    return dict(old.get("stages_s", {})), list(old.get("sittings_s", [old.get("total_s", 0.0)]))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--profile", default="default", help="default (the benchmark) or smoke (a pilot)")
    ap.add_argument("--dir", default=None, help="scratch workspace, emptied first (default: a temporary folder)")
    ap.add_argument("--resume", action="store_true", help="keep the workspace's products and the report's seconds")
    ap.add_argument("--targets", nargs="+", default=[], help="stages to rebuild (default: all)")
    args = ap.parse_args(argv)
    if args.resume and not args.dir:
        ap.error("--resume needs the --dir of the stopped rebuild")
    ws = Path(args.dir or tempfile.mkdtemp(prefix="bench_pipeline_")).resolve()
    stages, sittings = earlier_sittings(ws, args.profile) if args.resume else ({}, [])
    if not args.resume:
        shutil.rmtree(ws, ignore_errors=True)  # bare: no products, no DVC cache
    ws = workspace.prepare(ws, args.profile)
    t0, base = time.monotonic(), {"profile": args.profile, "device": device(), "target_total_s": TARGET_S,
                                  "floor_total_s": FLOOR_S, "workspace": str(ws)}

    def record(new: dict[str, float], complete: bool = False) -> None:
        now = round(time.monotonic() - t0, 1)
        merged = {**stages, **new}
        total = now if not sittings else round(sum(merged.values()), 1)
        write_report("pipeline", {**base, "complete": complete, "total_s": total, "sittings_s": [*sittings, now],
                                  "stages_s": merged})

    record(workspace.repro(ws, args.targets, on_stage=record), complete=not args.targets)


if __name__ == "__main__":
    main()
