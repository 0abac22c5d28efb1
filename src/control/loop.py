"""The closed loop: capture → controller step → apply, for a fixed number of control periods.

Step 0 is the image under the initial voltages; step t is the image after the t-th command. A step the
controller skips (module-count mismatch) holds the voltages and is logged; `max_skipped_steps` in a
row end the run with `ModuleCountError`. On any way out but a normal return the rig is vented here
(the rig's own context manager vents again when it closes).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from src.control.controller import StepResult, VisualController
from src.rig.base import Frame, Rig

log = logging.getLogger(__name__)


class ModuleCountError(RuntimeError):
    """Too many consecutive steps saw a different number of modules than the target has."""


@dataclass
class StepRecord:
    step: int
    frame: Frame
    volts: np.ndarray  # what the rig applied for this frame
    result: StepResult | None  # the step that produced `volts` (None at step 0)
    rig_ms: float


@dataclass
class Episode:
    steps_done: int
    probe_captures: int
    volts: np.ndarray


def run_episode(rig: Rig, controller: VisualController, steps: int, *, initial_volts: float | np.ndarray = 0.0,
                max_skipped_steps: int = 3, on_step: Callable[[StepRecord], None] | None = None) -> Episode:
    """Drive `rig` toward the controller's target for `steps` control periods."""
    if steps < 0 or max_skipped_steps < 1:
        raise ValueError(f"steps = {steps} must be >= 0 and max_skipped_steps = {max_skipped_steps} >= 1")
    on_step = on_step or (lambda record: None)
    volts = np.broadcast_to(np.asarray(initial_volts, float), (rig.n_modules, 3)).copy()
    try:
        t0 = time.perf_counter()
        frame = rig.step(volts)
        volts = rig.volts.copy()
        on_step(StepRecord(0, frame, volts, None, round(1000 * (time.perf_counter() - t0), 2)))
        probes = controller.prepare(rig, frame, volts)
        in_a_row = 0
        for t in range(1, steps + 1):
            result = controller.step(frame, volts, last=t == steps)
            if result.skipped:
                in_a_row += 1
                log.warning("step %d skipped (%s); holding the voltages [%d/%d in a row]", t, result.reason,
                            in_a_row, max_skipped_steps)
                if in_a_row >= max_skipped_steps:
                    raise ModuleCountError(f"step {t}: {result.reason} for {in_a_row} steps in a row "
                                           f"(max_skipped_steps = {max_skipped_steps}); run ended, rig vented")
            else:
                in_a_row = 0
                volts = result.volts
            t0 = time.perf_counter()
            frame = rig.step(volts)  # a skipped step re-applies the held voltages (and feeds a watchdog)
            volts = rig.volts.copy()
            on_step(StepRecord(t, frame, volts, result, round(1000 * (time.perf_counter() - t0), 2)))
    except BaseException:
        vent_quietly(rig)
        raise
    return Episode(steps, probes, volts)


def vent_quietly(rig: Rig) -> None:
    """Vent on the way out of an error: a second failure is logged, the first one is what propagates."""
    try:
        rig.vent()
    except Exception as e:  # the original error matters more; the rig's close() vents again
        log.error("vent after a failed run failed too: %s", e)
