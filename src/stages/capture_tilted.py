"""Stage `capture_tilted`: the single-module grid again, each sample on a mount tilted in depth.

    python -m src.stages.capture_tilted --out data/capture_tilted [--params params.yaml]

A module deep in a chain hangs from a plate that the bends above it tilt toward or away from the
camera. The canonical frame levels the in-plane part of that tilt; the depth part changes what the
front camera sees of the module (it is foreshortened and seen from above or below), and the level
grid never shows it: on the level-trained `ours`, a single module on a 20° mount gets a Δv 0.9–2.7 V
away from the same module on the level mount. This stage captures every grid voltage once more, each
sample on one mount pitch from `capture_tilted.pitch_deg` (seeded draw; positive swings the free end
away from the camera), into `<out>/grid/pitch_<deg>/` with the grid's ids, noise seeds and
resumable captures; with `side_view: true` also through the side camera, into
`<out>/side/pitch_<deg>/` (ours_2view). The sim tilts its base (`robot.base_pitch_deg`); on the
hardware rig the stage asks for the mount to be set to each pitch (a wedge under the mount).

The report (`<out>/summary.json`) also gives the depth tilt that chain module bases really show over
the pose plan (sim ground truth), which the chosen pitches should cover.
"""

from __future__ import annotations

import argparse
import copy
import json
import logging
import time
from pathlib import Path

import numpy as np

from src.config import deep_merge, load_params, load_rig_config
from src.data.capture import OneRobotAtATime, capture_set, config_hash, grid_plan, pose_plan
from src.data.coverage import module_turns

log = logging.getLogger("capture_tilted")


def pitch_dir(pitch: float) -> str:
    return f"pitch_{pitch:+g}"


def assign_pitches(n_samples: int, pitches: list[float], seed: int) -> np.ndarray:
    """One pitch per grid sample, every pitch equally often (a seeded shuffle of the repeated levels)."""
    if not pitches:
        raise ValueError("capture_tilted.pitch_deg: give at least one mount pitch")
    levels = np.resize(np.asarray(pitches, float), n_samples)
    return np.random.default_rng(seed).permutation(levels)


def chain_depth_tilts(rig_cfg: dict, plan: list) -> np.ndarray:
    """|depth tilt| (deg) of every chain module's base (modules 2..N) over `plan`, from the sim's bodies: the
    bottom plate of module m is the base of module m + 1."""
    turns = module_turns(rig_cfg, [(s.n_modules, s.volts) for s in plan if s.n_modules >= 2])
    return np.array([abs(float(t[m, 0])) for t in turns for m in range(len(t) - 1)])


def run_capture_tilted(capture: dict, tilted: dict, out: str | Path) -> dict:
    out = Path(out)
    rig_cfg = load_rig_config(capture["rig"], capture.get("rig_overrides", []))
    if tilted.get("side_view") and rig_cfg["kind"] != "sim":  # said before a single sample is captured
        raise ValueError(f"capture_tilted.side_view: the {rig_cfg['kind']} rig has no side camera yet; set "
                         "capture_tilted.side_view: false in params.yaml")
    v_max = float(rig_cfg["v_max"])
    grid = grid_plan(float(capture["grid_step_v"]), v_max, int(capture["seed"]))
    pitches = assign_pitches(len(grid), [float(p) for p in tilted["pitch_deg"]], int(tilted["seed"]))
    summary: dict = {"rig": capture["rig"], "pitch_deg": sorted(set(pitches.tolist())), "sets": {}, "side_sets": {}}
    t0 = time.perf_counter()
    for pitch in summary["pitch_deg"]:
        cfg = copy.deepcopy(rig_cfg)
        if cfg["kind"] == "sim":
            cfg["robot"]["base_pitch_deg"] = pitch
        else:
            input(f"Set the module's mount to {pitch:+g}° in depth (positive: free end away from the camera), "
                  "then press Enter ")
        plan = [s for s, p in zip(grid, pitches, strict=True) if p == pitch]
        views = [("grid", "sets", cfg)]
        if tilted.get("side_view"):  # the same samples through the side camera (ours_2view)
            views.append(("side", "side_sets", deep_merge(cfg, {"camera": {"side_view": True}})))
        for view, key, view_cfg in views:
            with OneRobotAtATime(view_cfg, prompt=None, view=None if view == "grid" else view) as rig_for:
                summary[key][pitch_dir(pitch)] = capture_set(plan, out / view / pitch_dir(pitch), rig_for,
                                                             config_hash(view_cfg), desc=f"{view} {pitch:+g}°")
    summary["grid_s"] = round(time.perf_counter() - t0, 1)
    if rig_cfg["kind"] == "sim":
        poses = pose_plan(int(capture["poses_per_n"]), capture["module_counts"], v_max, int(capture["seed"]),
                          tuple(capture["pose_coherence"]))
        tilts = chain_depth_tilts(rig_cfg, poses)
        if len(tilts):
            summary["chain_base_depth_tilt_deg"] = {"n": len(tilts), **{
                f"p{q}": round(float(np.percentile(tilts, q)), 2) for q in (50, 95, 99)},
                "max": round(float(tilts.max()), 2)}
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="data/capture_tilted")
    ap.add_argument("--params", default="params.yaml")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    summary = run_capture_tilted(load_params("capture", args.params), load_params("capture_tilted", args.params),
                                 args.out)
    log.info("%s", json.dumps(summary))


if __name__ == "__main__":
    main()
