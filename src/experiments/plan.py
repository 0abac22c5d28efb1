"""What an experiment runs: its targets, one `RunSpec` per run, and the noise streams of each."""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass

import numpy as np

from src.control import TargetError, VisualController
from src.experiments.conditions import NOMINAL
from src.experiments.outputs import safe_name
from src.experiments.targets import CUSTOM, image_frame, posture_targets, user_voltages
from src.rig import Frame

log = logging.getLogger("experiment")


@dataclass(frozen=True)
class RunSpec:
    variant: str
    condition: str
    n_modules: int
    posture: str
    trial: int

    @property
    def series(self) -> str:
        return self.variant if self.condition == NOMINAL else f"{self.variant}:{self.condition}"

    @property
    def run_id(self) -> str:
        return safe_name(f"{self.series}_n{self.n_modules}_{self.posture}_t{self.trial}")

    def fields(self) -> dict:
        return {"run": self.run_id, "series": self.series, **dataclasses.asdict(self)}


# Sensor-noise streams. Each kind ends in its own tag word (7, 8, 9) and a camera's side stream appends 1 to its
# front one (`SimRig.reseed`), so no two streams coincide, whatever the trial or condition counts. (A tag also
# keeps the last word non-zero: numpy's SeedSequence ignores trailing zeros.)
def target_seed(seed: int, n: int, target_index: int) -> list[int]:
    """The noise streams of a target's capture: `target_index` is its place in `plan_targets` (N-major)."""
    return [seed, n, target_index, 7]


def scored_seed(seed: int, n: int, target_index: int, condition_index: int) -> list[int]:
    """The noise streams of a target captured again under a scene-only condition (`scored_target`)."""
    return [seed, n, target_index, 1 + condition_index, 8]


def run_seed(seed: int, n: int, target_index: int, trial: int, condition_index: int) -> list[int]:
    """The noise streams of one run (the sensor noise of its captures), given its target's place in the plan."""
    return [seed, n, target_index, trial, 1 + condition_index, 9]


PlannedTarget = tuple[int, str, np.ndarray | None, Frame | None]  # (N, posture, hidden volts, given target frame)


def plan_targets(cfg: dict, controllers: dict[str, VisualController]) -> list[PlannedTarget]:
    """(N, posture, hidden volts or None, target frame or None) for every target of the experiment."""
    target, v_max = cfg["target"], float(cfg["rig"]["v_max"])
    if target["voltages"] is not None:
        volts = user_voltages(target["voltages"], v_max)
        return [(len(volts), CUSTOM, volts, None)]
    if target["image"] is not None:
        frame = image_frame(target["image"], target.get("labels"))
        camera = (cfg["rig"]["sim"] if cfg["rig"]["kind"] == "emulated" else cfg["rig"]).get("camera") or {}
        size = (camera.get("height"), camera.get("width"))
        if None not in size and frame.image.shape[:2] != size:
            raise TargetError(f"target.image {target['image']}: {frame.image.shape[1]}x{frame.image.shape[0]} px, "
                              f"but rig={cfg['rig']['kind']} captures {size[1]}x{size[0]}")
        first = next(iter(controllers.values()))
        n = first.perception.observe(frame).n_modules
        if not 1 <= n <= 5:
            raise TargetError(f"target.image {target['image']}: {n} modules detected (expected 1..5)")
        log.info("target.image %s: %d modules", target["image"], n)
        return [(n, CUSTOM, None, frame)]
    return [(n, posture, volts, None) for n, posture, volts in posture_targets(cfg)]
