"""Stage `capture`: the single-module voltage grid, random poses for N = 1..5, held-out poses, and held-out hard
chains (strongly bent, in depth as much as sideways).

    python -m src.stages.capture --out data/capture [--params params.yaml]
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path

from src.config import load_params, load_rig_config
from src.data.capture import (
    OneRobotAtATime,
    capture_set,
    config_hash,
    grid_plan,
    hard_pose_plan,
    pose_plan,
    training_pose_plan,
)

log = logging.getLogger("capture")


def run_capture(params: dict, out: str | Path) -> dict:
    """Capture both sets into `out`; returns timings and counts (also written to out/summary.json)."""
    out = Path(out)
    rig_cfg = load_rig_config(params["rig"], params.get("rig_overrides", []))
    if "settle" in rig_cfg:  # the physical rig settles ≈1 s per capture sample, 5 s in closed-loop control
        rig_cfg["settle_s"] = float(rig_cfg["settle"]["capture_s"])
    v_max = float(rig_cfg["v_max"])
    rig_hash = config_hash(rig_cfg)
    summary = {"rig": params["rig"], "rig_config_hash": rig_hash}
    with OneRobotAtATime(rig_cfg) as rig_for:
        t0 = time.perf_counter()
        grid = grid_plan(float(params["grid_step_v"]), v_max, int(params["seed"]))
        summary["grid"] = capture_set(grid, out / "grid", rig_for, rig_hash, desc="grid")
        summary["grid_s"] = round(time.perf_counter() - t0, 1)
        t0 = time.perf_counter()
        coherence = tuple(params["pose_coherence"])
        poses = training_pose_plan(params, v_max)
        summary["poses"] = capture_set(poses, out / "poses", rig_for, rig_hash, annotate=True, desc="poses")
        summary["poses_s"] = round(time.perf_counter() - t0, 1)
        # Held-out poses with their own seed: evaluation only, never trained on.
        t0 = time.perf_counter()
        heldout = pose_plan(int(params["heldout_per_n"]), params["module_counts"], v_max, int(params["heldout_seed"]),
                            coherence)
        summary["heldout"] = capture_set(heldout, out / "heldout", rig_for, rig_hash, annotate=True, desc="held-out")
        summary["heldout_s"] = round(time.perf_counter() - t0, 1)
        t0 = time.perf_counter()
        hard = hard_pose_plan(int(params["hard_per_n"]), params["module_counts"], v_max, int(params["hard_seed"]))
        summary["hard"] = capture_set(hard, out / "hard", rig_for, rig_hash, annotate=True, desc="hard chains")
        summary["hard_s"] = round(time.perf_counter() - t0, 1)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="data/capture")
    ap.add_argument("--params", default="params.yaml")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    summary = run_capture(load_params("capture", args.params), args.out)
    log.info("grid %s in %.1fs, poses %s in %.1fs", summary["grid"], summary["grid_s"],
             summary["poses"], summary["poses_s"])


if __name__ == "__main__":
    main()
