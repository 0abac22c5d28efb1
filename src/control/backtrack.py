"""Step acceptance on what the controller itself sees: a step that moved the robot away from the target is taken back.

In a chain the learned step often passes closer to the target than where it settles: a run's best step lies
below its final one (each run's `nmse_curve` in `reports/experiments/structural/runs/*/summary.json`). The
controller cannot see the metric, but it sees a proxy of it: how far the robot's outline in the image lies from
the target's (`silhouette_discrepancy`). Its patch masks are no such proxy: each module is read alone in its own
frame, and a step that bends a chain most of the way to the target can leave every patch farther from its target.
So every step is judged by the image it produced. A step that did not raise the discrepancy is accepted, and the
next one is the network's, from there. A step that raised it is taken back: the next command restarts from the
best state seen, along the step that left it, `shrink` times as far, and every later step keeps the smaller
scale. This is a backtracking line search along the network's direction; it needs no extra capture and no model.
With `end_at_best_below` the run's last command returns to the volts of the best image seen since the first step
(the unjudged warm-up steps included, where a chain often passes nearest its target and leaves it again), so a
run ends at the best state it has seen instead of on an unjudged step; but only when that image's outline
overlaps the target's: under a distorted view (the feedback affine) every outline lies far from the target's and
the lowest is no better a state than any other."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from src.control.law import control_update


def silhouette_discrepancy(module_masks: np.ndarray, target_module_masks: np.ndarray) -> float:
    """1 − IoU of the robot's silhouette (the union of its (N, H, W) module masks) against the target image's
    (0: the same outline; 0 also when both are empty)."""
    robot, target = np.asarray(module_masks, bool).any(0), np.asarray(target_module_masks, bool).any(0)
    if robot.shape != target.shape:
        raise ValueError(f"silhouette_discrepancy: the image is {robot.shape[0]}x{robot.shape[1]} px, the target "
                         f"image {target.shape[0]}x{target.shape[1]}")
    union = np.logical_or(robot, target).sum()
    return float(np.logical_xor(robot, target).sum() / union) if union else 0.0


@dataclass
class _Best:
    discrepancy: float
    volts: np.ndarray  # the command that produced the best image
    v_hat: np.ndarray  # the network's estimate read from that image
    gain: float  # the gain of the step taken from it


class StepBacktrack:
    """Judges each step by the discrepancy of the image it produced; see the module docstring.

    `warmup_steps`: the first steps are the network's unjudged. The first step from the vented robot often passes
    through a worse outline on its way (a twist bends the wrong way first); judged, it would be taken back and
    the run would crawl from the start. `tolerance`: a step counts as worse when it raises the discrepancy by
    more than this fraction of the best (the sensor noise of one capture moves it by a fraction of a percent).
    `shrink`: the scale a taken-back step is shortened by, each time. `end_at_best_below`: the last command goes
    back to the best image's volts when its discrepancy is below this (0: never)."""

    def __init__(self, v_max: float, warmup_steps: float = 2, tolerance: float = 0.02, shrink: float = 0.5,
                 end_at_best_below: float = 0.0) -> None:
        if not warmup_steps >= 0 or warmup_steps != int(warmup_steps):
            raise ValueError(f"backtrack: warmup_steps = {warmup_steps} must be a whole number >= 0")
        if not tolerance >= 0.0:
            raise ValueError(f"backtrack: tolerance = {tolerance} must be >= 0")
        if not 0.0 < shrink < 1.0:
            raise ValueError(f"backtrack: shrink = {shrink} must be in (0, 1)")
        if not 0.0 <= end_at_best_below <= 1.0:
            raise ValueError(f"backtrack: end_at_best_below = {end_at_best_below} must be in [0, 1]")
        self.v_max, self.warmup_steps = float(v_max), int(warmup_steps)
        self.tolerance, self.shrink = float(tolerance), float(shrink)
        self.end_at_best_below = float(end_at_best_below)
        self.reset()

    def reset(self) -> None:
        self.best: _Best | None = None  # the best judged state, the one a taken-back step restarts from
        self.best_seen: tuple[float, np.ndarray] | None = None  # the lowest discrepancy since the start, its volts
        self.accepted = 0  # images seen and not taken back, the start's included
        self.scale = 1.0
        self.taken_back = 0

    def worse(self, discrepancy: float) -> bool:
        """Whether the image just seen is worse than the best state's (never at the first step)."""
        return self.best is not None and discrepancy > self.best.discrepancy * (1.0 + self.tolerance)

    def take_back(self, last: bool = False) -> np.ndarray:
        """The command after a worse step: from the best state, along its step, `shrink` times as far as before
        (or, as the last command, the best image's volts when it counts)."""
        if (final := self._final_at_best(last)) is not None:
            return final
        self.scale *= self.shrink
        self.taken_back += 1
        best = self.best
        return control_update(best.volts, best.v_hat, best.gain * self.scale, self.v_max)

    def accept(self, discrepancy: float, volts: np.ndarray, v_hat: np.ndarray, gain: float,
               last: bool = False) -> np.ndarray:
        """The command after an accepted step: the network's from here, at the current scale; this state is the
        best now (once the warm-up steps are done). As the last command: the best image's volts when it counts, this
        one's included."""
        # a taken-back image is never the lowest: it lies above the best judged state, which lies at or above this
        if self.accepted >= 1 and (self.best_seen is None or discrepancy < self.best_seen[0]):
            self.best_seen = (float(discrepancy), np.array(volts, float))
        self.accepted += 1
        if self.accepted > self.warmup_steps:
            self.best = _Best(float(discrepancy), np.array(volts, float), np.array(v_hat, float), float(gain))
        if (final := self._final_at_best(last)) is not None:
            return final
        return control_update(volts, v_hat, gain * self.scale, self.v_max)

    def _final_at_best(self, last: bool) -> np.ndarray | None:
        """As the last command, the best image's volts when it counts (below `end_at_best_below`); else None."""
        if last and self.best_seen is not None and self.best_seen[0] < self.end_at_best_below:
            return self.best_seen[1].copy()
        return None
