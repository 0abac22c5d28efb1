"""How far the chains of a pose plan turn, in depth and in the image plane: what a training set covers.

A module's turn is the direction of its bottom plate's normal (the sim's ground truth, `SimRig.plate_normal`),
split into the angle toward or away from the front camera (depth, which foreshortens the module in the front
image) and the angle sideways (in the image plane). The tip module turns furthest: every bend above it adds up.
Physics only (static solves, nothing rendered), so a plan of hundreds of poses takes seconds.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

# the front camera sits on -y looking +y (src/rig/sim_model.py): y is depth, x the image plane's horizontal
DEPTH_AXIS, PLANE_AXIS, DOWN_AXIS = 1, 0, 2


def module_turns(rig_cfg: dict, plans: Iterable[tuple[int, np.ndarray]]) -> list[np.ndarray]:
    """For each (n_modules, volts) of `plans`: an (n, 2) array of every module's (depth, in-plane) turn in degrees,
    signed (depth > 0: the module's lower end away from the camera)."""
    from src.rig.sim import SimRig  # sim ground truth only

    rigs: dict[int, SimRig] = {}
    out = []
    try:
        for n, volts in plans:
            if n not in rigs:
                rigs[n] = SimRig(rig_cfg, n)
            rig = rigs[n]
            rig.apply(np.asarray(volts, float).reshape(n, 3))
            rig.settle()
            turns = []
            for m in range(n):
                axis = rig.plate_normal(m)
                axis = axis if axis[DOWN_AXIS] >= 0 else -axis
                turns.append([np.degrees(np.arctan2(axis[DEPTH_AXIS], axis[DOWN_AXIS])),
                              np.degrees(np.arctan2(axis[PLANE_AXIS], axis[DOWN_AXIS]))])
            out.append(np.array(turns))
    finally:
        for rig in rigs.values():
            rig.close()
    return out


def _spread(values: np.ndarray) -> dict:
    a = np.abs(values)
    return {"p50": round(float(np.percentile(a, 50)), 1), "p90": round(float(np.percentile(a, 90)), 1),
            "max": round(float(a.max()), 1)}


def coverage_summary(turns: dict[str, list[np.ndarray]], reference: str) -> dict:
    """Per set and module count: the tip module's |depth| and |in-plane| turn (p50, p90, max); and per other set
    the share of its tips that turn further in depth than any tip of `reference` (the training set) at that N."""
    summary: dict = {}
    ref_max: dict[int, float] = {}
    for chain in turns[reference]:
        ref_max[len(chain)] = max(ref_max.get(len(chain), 0.0), abs(float(chain[-1, 0])))
    for name, chains in turns.items():
        per_n: dict = {}
        for n in sorted({len(c) for c in chains}):
            tips = np.array([c[-1] for c in chains if len(c) == n])
            row = {"chains": len(tips), "tip_depth_deg": _spread(tips[:, 0]), "tip_plane_deg": _spread(tips[:, 1])}
            if name != reference and n in ref_max:
                row["beyond_training_depth"] = round(float(np.mean(np.abs(tips[:, 0]) > ref_max[n])), 3)
            per_n[str(n)] = row
        summary[name] = per_n
    return summary
