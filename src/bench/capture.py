"""Default-profile capture time on this machine (target: grid + poses under 5 minutes), and what the worker
processes gain: the grid captured once in one process and once in one worker per core.

The physical rig needs ≈30 min (≈25 min grid, ≈5 min poses, settling ≈1 s per sample).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from src.bench import write_report
from src.config import ROOT, load_params, load_rig_config
from src.core.workers import worker_count
from src.data.capture import OneRobotAtATime, capture_set, config_hash, grid_plan
from src.stages.capture import run_capture


def grid_seconds(params: dict, workers: int, out: Path) -> float:
    rig_cfg = load_rig_config(params["rig"], params.get("rig_overrides", []))
    grid = grid_plan(float(params["grid_step_v"]), float(rig_cfg["v_max"]), int(params["seed"]))
    t0 = time.perf_counter()
    with OneRobotAtATime(rig_cfg) as rig_for:
        capture_set(grid, out, rig_for, config_hash(rig_cfg), desc=f"grid, {workers} worker(s)", workers=workers)
    return time.perf_counter() - t0


def main() -> None:
    params = load_params("capture", ROOT / "params.yaml")
    workers = worker_count()
    with tempfile.TemporaryDirectory(prefix="bench_capture_") as out:
        s = run_capture(params, out)
        one = grid_seconds(params, 1, Path(out) / "grid_one_process")
    samples = s["grid"]["planned"] + s["poses"]["planned"]
    write_report("capture", {
        "profile": "default", "workers": workers, "grid_s": s["grid_s"], "poses_s": s["poses_s"],
        "total_s": round(s["grid_s"] + s["poses_s"], 1), "target_total_s": 300,
        "grid_samples": s["grid"]["planned"], "pose_samples": s["poses"]["planned"],
        "ms_per_sample": round(1000 * (s["grid_s"] + s["poses_s"]) / samples, 1),
        "grid_s_one_process": round(one, 1), "grid_speedup_workers": round(one / s["grid_s"], 2),
    })


if __name__ == "__main__":
    main()
