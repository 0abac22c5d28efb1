"""Is the target a fixed point of the controller? Runs that start at the target's own voltages.

    python -m scripts.fixed_point                                   # ours and paper, backward, N = 1..3
    python -m scripts.fixed_point --variants ours --postures backward forward --modules 2 3 \
        --out reports/analysis/fixed_point.json

A run of the structural experiment starts from the vented robot; here it starts at the hidden target
voltages, with the same target capture, perception, controller and step budget. A controller whose
reading of the masks is right holds still (its Δv ≈ 0); one that walks away shows where the final error
of the normal runs comes from: not the path from 0 V (a basin of attraction) but what the controller
believes the target is (a fixed point elsewhere), which no gain or step budget can fix.
`--perception oracle` gives the controller the sim's ground-truth masks: what is left is the network's.
Reports, per run and step, the mean |v − v_target| of every module (top → tip) and the tip error (mm,
split into image plane and depth, sim ground truth).
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np


def drift(variants: list[str], module_counts: list[int], postures: list[str], steps: int | None = None,
          models_dir: str | Path | None = None, perception: str | None = None,
          overrides: list[str] | tuple[str, ...] = ()) -> dict:
    """Runs from the target voltages on the simulated rig; returns {run: per-step records}."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from src.control.controller import TargetError
    from src.control.loop import ModuleCountError, run_episode
    from src.control.variants import build_controller
    from src.experiments import metrics as M
    from src.experiments.conditions import with_side_view
    from src.experiments.config import compose_config
    from src.experiments.plan import run_seed, target_seed
    from src.experiments.targets import capture_target, posture_volts
    from src.rig import make_rig

    cfg = compose_config(["exp=structural", *overrides])
    steps = int(cfg["steps"]) if steps is None else int(steps)
    v_max = float(cfg["rig"]["v_max"])
    models = Path(models_dir or cfg["models_dir"])
    exp_variants = cfg["exp"]["variants"]
    unknown = sorted(set(variants) - set(exp_variants))
    if unknown:
        raise ValueError(f"--variants {unknown}: not variants of exp=structural ({sorted(exp_variants)})")
    cache: dict = {}
    controllers = {v: build_controller(v, exp_variants[v], models_dir=models, v_max=v_max, perception=perception,
                                       cache=cache)
                   for v in variants}
    if any(getattr(c.perception, "uses_side", False) for c in controllers.values()):
        cfg = with_side_view(cfg)
    rig_cfg = {**cfg["rig"], "frames_per_capture": cfg["frames_per_capture"]}
    runs: dict[str, dict] = {}
    for n in module_counts:
        with make_rig(rig_cfg, n) as rig:
            for p_index, posture in enumerate(postures):
                volts = posture_volts(cfg["postures"], posture, n, v_max)
                p_seed = _structural_index(cfg["exp"], n, posture, p_index)
                target = capture_target(rig, posture, volts, target_seed(cfg["seed"], n, p_seed))
                for name, controller in controllers.items():
                    records: list[dict] = []

                    def on_step(record, target_volts=volts, target=target, records=records) -> None:
                        plane, depth = M.tip_error_split_mm(target.frame.backbone_mm, record.frame.backbone_mm)
                        err = np.abs(np.asarray(record.volts) - target_volts).mean(axis=1)
                        records.append({"step": record.step, "module_volt_error": [round(float(e), 3) for e in err],
                                        "tip_plane_mm": round(plane, 1), "tip_depth_mm": round(depth, 1),
                                        "volts": np.round(record.volts, 3).tolist()})

                    run_id = f"{name}_n{n}_{posture}"
                    rig.vent()
                    rig.reseed(run_seed(cfg["seed"], n, p_seed, 0, 0))
                    try:
                        controller.set_target(target.frame, n)
                        run_episode(rig, controller, steps, initial_volts=volts, on_step=on_step)
                    except (TargetError, ModuleCountError) as e:  # as in the experiments: recorded, not raised
                        runs[run_id] = {"variant": name, "n_modules": n, "posture": posture, "error": str(e)}
                        print(f"{run_id}: failed ({e})", flush=True)
                        continue
                    runs[run_id] = {"variant": name, "n_modules": n, "posture": posture,
                                    "target_volts": volts.tolist(), "steps": records}
                    print(f"{run_id}: module |dv| at the end {records[-1]['module_volt_error']} V, "
                          f"tip {records[-1]['tip_plane_mm']} mm in the image plane, "
                          f"{records[-1]['tip_depth_mm']} mm in depth", flush=True)
    return {"steps": steps, "models_dir": str(models), "perception": perception or "learned", "runs": runs}


def _structural_index(exp: dict, n: int, posture: str, fallback: int) -> int:
    """The target's index in the structural experiment's plan (`plan.plan_targets`, N-major), which seeds its
    noise streams (`plan.target_seed`, `plan.run_seed`): the target capture and the sensor noise are then the
    ones of the experiment's run from 0 V."""
    if n in exp["module_counts"] and posture in exp["postures"]:
        return exp["module_counts"].index(n) * len(exp["postures"]) + exp["postures"].index(posture)
    return fallback


def table(result: dict) -> str:
    """Markdown: per run, the mean |v − v_target| per module and the tip error after step 1 and at the end."""
    lines = ["| run | after step 1: |v − v_target| per module, V | at the end | tip at the end, mm (plane / depth) |",
             "|---|---|---|---|"]
    for run_id, run in result["runs"].items():
        if "error" in run:
            lines.append(f"| {run_id} | failed: {run['error']} | | |")
            continue
        first, last = run["steps"][min(1, len(run["steps"]) - 1)], run["steps"][-1]
        lines.append(f"| {run_id} | {' / '.join(map(str, first['module_volt_error']))} | "
                     f"{' / '.join(map(str, last['module_volt_error']))} | "
                     f"{last['tip_plane_mm']} / {last['tip_depth_mm']} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--variants", nargs="+", default=["ours", "paper"])
    parser.add_argument("--modules", nargs="+", type=int, default=[1, 2, 3])
    parser.add_argument("--postures", nargs="+", default=["backward"])
    parser.add_argument("--steps", type=int, default=None, help="control steps (default: the experiments')")
    parser.add_argument("--models", type=Path, default=None, help="checkpoints (default: models_dir)")
    parser.add_argument("--perception", choices=["learned", "oracle"], default=None,
                        help="oracle: the sim's ground-truth masks instead of the segmenters (default: learned)")
    parser.add_argument("--override", nargs="*", default=[], metavar="KEY=VALUE",
                        help="Hydra overrides of the experiment config, e.g. exp.variants.ours.gain=0.5")
    parser.add_argument("--out", type=Path, default=None, help="write the per-step records as JSON here")
    args = parser.parse_args(argv)
    result = drift(args.variants, args.modules, args.postures, args.steps, args.models, args.perception, args.override)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(table(result))


if __name__ == "__main__":
    main()
