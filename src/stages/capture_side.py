"""Stage `capture_side`: the grid and pose sets again, seen by the second (side) camera.

    python -m src.stages.capture_side --out data/capture_side [--params params.yaml]

The same plans as `capture` (voltages, seeds; params.yaml `capture`), on the rig with the overrides of
`capture_side` (the sim's `camera.side_view=true`); each sample keeps its id and stores the side image
and its label map (LabelMe JSON beside the pose images, for the side module segmenter). Depth
bending, nearly invisible to the front camera, is in the side camera's image plane. Resumable like
`capture`.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path

from src.config import load_params, load_rig_config
from src.data.capture import OneRobotAtATime, capture_set, config_hash, grid_plan, training_pose_plan

log = logging.getLogger("capture_side")


def run_capture_side(capture: dict, side: dict, out: str | Path) -> dict:
    out = Path(out)
    rig_cfg = load_rig_config(capture["rig"], [*capture.get("rig_overrides", []), *side["rig_overrides"]])
    v_max, rig_hash = float(rig_cfg["v_max"]), config_hash(rig_cfg)
    plans = {"grid": lambda: grid_plan(float(capture["grid_step_v"]), v_max, int(capture["seed"])),
             "poses": lambda: training_pose_plan(capture, v_max)}
    unknown = set(side["sets"]) - set(plans)
    if unknown:
        raise ValueError(f"capture_side.sets: unknown sets {sorted(unknown)} (expected some of {sorted(plans)})")
    summary: dict = {"rig": capture["rig"], "rig_config_hash": rig_hash, "view": side["view"]}
    with OneRobotAtATime(rig_cfg, view=side["view"]) as rig_for:
        for name in side["sets"]:
            t0 = time.perf_counter()
            summary[name] = capture_set(plans[name](), out / name, rig_for, rig_hash, annotate=name != "grid",
                                        desc=f"{side['view']} {name}")
            summary[f"{name}_s"] = round(time.perf_counter() - t0, 1)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="data/capture_side")
    ap.add_argument("--params", default="params.yaml")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    summary = run_capture_side(load_params("capture", args.params), load_params("capture_side", args.params), args.out)
    log.info("%s", json.dumps(summary))


if __name__ == "__main__":
    main()
