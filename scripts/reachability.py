"""Can the robot take the target's shape at all under a condition? The best shape any voltages give.

    python -m scripts.reachability                                    # exp=payload, its payload condition
    python -m scripts.reachability --exp payload --condition payload --modules 5 \
        --postures twisted forward --out reports/analysis/reachability.json

The experiments capture every target in the nominal scene and then control under the condition. Where the
condition changes the physics (a mass hung from the tip), the target's shape may be out of reach: then no
controller, however good its perception, gets the shape error down to the nominal runs', and a criterion
such as "within 1.5× of nominal" measures the robot, not the controller. For each target posture this
reports, from the sim's ground truth (no camera, no learned model):
- `open_loop`: the shape error under the condition at the target's own voltages (what ignoring the load gives);
- `best`: the least shape error any voltages in [0, V_max] reach under the condition: bounded least squares on
  the backbone points over all 3N voltages, each evaluation one static solve, started from the target's
  voltages and from mid-range; `saturated` counts the voltages that end at a bound.
Shape error as in the experiments (`metrics.shape_errors_mm`): mean backbone point distance and tip distance.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np


def _shape(rig, volts: np.ndarray) -> np.ndarray:
    rig.apply(np.clip(volts, 0.0, rig.v_max).reshape(rig.n_modules, 3))
    rig.settle()
    return rig.backbone_mm()


def best_voltages(rig, target_backbone: np.ndarray, starts: list[np.ndarray], max_evals: int = 400) -> dict:
    """The voltages in [0, V_max] whose shape under `rig`'s physics is nearest `target_backbone`."""
    from scipy.optimize import least_squares

    from src.experiments.metrics import shape_errors_mm

    def residual(x: np.ndarray) -> np.ndarray:
        return (_shape(rig, x)[1:] - target_backbone[1:]).ravel()  # the base point never moves

    best = None
    margin = 0.05 * rig.v_max  # a start on a bound stalls: the one-sided difference there sees a clipped, flat side
    for x0 in starts:
        fit = least_squares(residual, np.clip(np.ravel(x0), margin, rig.v_max - margin), bounds=(0.0, rig.v_max),
                            diff_step=1e-3, max_nfev=max_evals, x_scale=1.0)
        if best is None or fit.cost < best.cost:
            best = fit
    volts = best.x.reshape(rig.n_modules, 3)
    backbone_mm, tip_mm = shape_errors_mm(target_backbone, _shape(rig, best.x))
    at_bound = int(np.sum((best.x < 1e-3) | (best.x > rig.v_max - 1e-3)))
    return {"volts": np.round(volts, 3).tolist(), "backbone_mm": round(backbone_mm, 2), "tip_mm": round(tip_mm, 2),
            "saturated": at_bound, "evaluations": int(best.nfev)}


def reachability(exp: str = "payload", condition: str = "payload", module_counts: list[int] | None = None,
                 postures: list[str] | None = None, overrides: list[str] | tuple[str, ...] = (),
                 max_evals: int = 400) -> dict:
    """{run: open-loop and best shape errors} for the experiment's targets under `condition` (sim only)."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from src.experiments.conditions import condition_rig_config
    from src.experiments.config import compose_config
    from src.experiments.metrics import shape_errors_mm
    from src.experiments.targets import posture_volts
    from src.rig.sim import SimRig

    cfg = compose_config([f"exp={exp}", "rig=sim", *overrides])
    conditions = cfg["exp"]["conditions"]
    if condition not in conditions:
        raise ValueError(f"--condition {condition!r}: not a condition of exp={exp} ({sorted(conditions)})")
    v_max = float(cfg["rig"]["v_max"])
    loaded_cfg, _ = condition_rig_config(cfg["rig"], conditions[condition] or {})
    result: dict[str, dict] = {}
    for n in module_counts or cfg["exp"]["module_counts"]:
        nominal, loaded = SimRig(cfg["rig"], n), SimRig(loaded_cfg, n)
        try:
            for posture in postures or cfg["exp"]["postures"]:
                volts = posture_volts(cfg["postures"], posture, n, v_max)
                target = _shape(nominal, volts)
                open_backbone, open_tip = shape_errors_mm(target, _shape(loaded, volts))
                best = best_voltages(loaded, target, [volts, np.full_like(volts, v_max / 2)], max_evals)
                result[f"n{n}_{posture}"] = {
                    "n_modules": n, "posture": posture, "condition": condition,
                    "target_volts": volts.tolist(),
                    "open_loop": {"backbone_mm": round(open_backbone, 2), "tip_mm": round(open_tip, 2)},
                    "best": best,
                }
        finally:
            nominal.close()
            loaded.close()
    return result


def table(result: dict) -> str:
    lines = ["| target | open loop: backbone / tip mm | best: backbone / tip mm | voltages at a bound |",
             "|---|---|---|---|"]
    for run_id, r in result.items():
        o, b = r["open_loop"], r["best"]
        lines.append(f"| {run_id} | {o['backbone_mm']:.1f} / {o['tip_mm']:.1f} | {b['backbone_mm']:.1f} / "
                     f"{b['tip_mm']:.1f} | {b['saturated']} of {3 * r['n_modules']} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--exp", default="payload")
    parser.add_argument("--condition", default="payload")
    parser.add_argument("--modules", type=int, nargs="+", default=None, help="default: the experiment's")
    parser.add_argument("--postures", nargs="+", default=None, help="default: the experiment's")
    parser.add_argument("--max-evals", type=int, default=400, help="static solves per start")
    parser.add_argument("--override", action="append", default=[], help="a Hydra override, e.g. rig.robot.X=Y")
    parser.add_argument("--out", type=Path, default=None, help="also write the result as JSON")
    args = parser.parse_args(argv)
    result = reachability(args.exp, args.condition, args.modules, args.postures, args.override, args.max_evals)
    print(table(result))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
