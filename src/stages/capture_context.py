"""Stage `capture_context`: the single-module grid again, the driven module among passive neighbours.

    python -m src.stages.capture_context --out data/capture_context [--params params.yaml]

A module inside a chain does not look like a module on its own: the neighbours hide its muscle ends,
their plates sit on its own, and it is seen from another height. The controllers measure that as
`context_gap`: on `ours`, a module between two *unactuated* neighbours gets a Δv 1.4 V away from the
same module on its own. This stage captures every grid voltage once more on the driven module at one
chain position from `capture_context.positions` (seeded, each equally often), with a passive (0 V)
neighbour below it and every module above it passive: a chain of min(position + 1, max_modules)
modules. Each sample also gets one mount pitch from `pitch_deg` (as `capture_tilted`), so the driven
module's base is tilted in depth as the bends above tilt it in a real chain. Only the driven module's
voltages vary, so this is still single-module data: each image gives one pair, the driven module's
(`Sample.driven`). Files go to `<out>/grid/context_pitch_<deg>/` with the grid's ids and noise seeds,
resumable; with `side_view: true` also through the side camera, into `<out>/side/context_pitch_<deg>/`.
On the hardware rig the stage asks for each mount pitch and for each chain of passive modules.
"""

from __future__ import annotations

import argparse
import copy
import json
import logging
import time
from pathlib import Path

from src.config import deep_merge, load_params, load_rig_config
from src.data.capture import OneRobotAtATime, Sample, capture_set, config_hash, grid_plan
from src.stages.capture_tilted import assign_pitches, pitch_dir

log = logging.getLogger("capture_context")


def context_plan(grid: list[Sample], positions: list[int], max_modules: int, seed: int) -> list[Sample]:
    """Each grid sample on the driven module at one chain position (1 = top), the other modules at 0 V."""
    if not positions or min(positions) < 1 or max(positions) > max_modules:
        raise ValueError(f"capture_context.positions: give chain positions within 1..{max_modules} "
                         f"(max_modules), got {positions}")
    # the same balanced, seeded draw as the mount pitches (any list of levels)
    drawn = assign_pitches(len(grid), [float(p) for p in positions], seed).astype(int)
    plan = []
    for sample, pos in zip(grid, drawn, strict=True):
        n = min(int(pos) + 1, max_modules)
        volts = [(0.0, 0.0, 0.0)] * n
        volts[pos - 1] = sample.volts[0]
        plan.append(Sample(sample.id, n, tuple(volts), sample.seed, driven=int(pos) - 1))
    return plan


def run_capture_context(capture: dict, context: dict, out: str | Path) -> dict:
    out = Path(out)
    rig_cfg = load_rig_config(capture["rig"], capture.get("rig_overrides", []))
    if context.get("side_view") and rig_cfg["kind"] != "sim":  # said before a single sample is captured
        raise ValueError(f"capture_context.side_view: the {rig_cfg['kind']} rig has no side camera yet; set "
                         "capture_context.side_view: false in params.yaml")
    grid = grid_plan(float(capture["grid_step_v"]), float(rig_cfg["v_max"]), int(capture["seed"]))
    seed = int(context["seed"])
    plan = context_plan(grid, [int(p) for p in context["positions"]], int(context["max_modules"]), seed)
    pitches = assign_pitches(len(plan), [float(p) for p in context["pitch_deg"]], seed + 1)
    summary: dict = {"rig": capture["rig"], "pitch_deg": sorted(set(pitches.tolist())),
                     "positions": {str(p): int(sum(s.driven == p - 1 for s in plan)) for p in context["positions"]},
                     "sets": {}, "side_sets": {}}
    t0 = time.perf_counter()
    for pitch in summary["pitch_deg"]:
        cfg = copy.deepcopy(rig_cfg)
        if cfg["kind"] == "sim":
            cfg["robot"]["base_pitch_deg"] = pitch
        else:
            input(f"Set the mount to {pitch:+g}° in depth (positive: free end away from the camera), then press Enter ")
        subset = sorted((s for s, p in zip(plan, pitches, strict=True) if p == pitch),
                        key=lambda s: (s.n_modules, s.id))  # each chain is built once
        name = f"context_{pitch_dir(pitch)}"
        views = [("grid", "sets", cfg)]
        if context.get("side_view"):  # the same samples through the side camera (ours_2view)
            views.append(("side", "side_sets", deep_merge(cfg, {"camera": {"side_view": True}})))
        for view, key, view_cfg in views:
            prompt = (f"Mount {pitch:+g}°: hang a chain of {{n}} modules (the plan drives one, the others stay at "
                      "0 V), then press Enter ")
            with OneRobotAtATime(view_cfg, prompt, view=None if view == "grid" else view) as rig_for:
                summary[key][name] = capture_set(subset, out / view / name, rig_for, config_hash(view_cfg),
                                                 desc=f"{view} {pitch:+g}°")
    summary["grid_s"] = round(time.perf_counter() - t0, 1)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="data/capture_context")
    ap.add_argument("--params", default="params.yaml")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    summary = run_capture_context(load_params("capture", args.params), load_params("capture_context", args.params),
                                  args.out)
    log.info("%s", json.dumps(summary))


if __name__ == "__main__":
    main()
