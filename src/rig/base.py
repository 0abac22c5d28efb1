"""The one interface both rigs implement: apply voltages, settle, capture, vent, close.

Safety lives here, not in each rig: every command is validated (shape, finiteness) and clipped to
[0, V_max] before a rig sees it, and the context manager vents on every exit path (normal exit,
exception, Ctrl-C, SIGTERM).
"""

from __future__ import annotations

import contextlib
import logging
import signal
import threading
from abc import ABC, abstractmethod
from collections.abc import Iterator
from dataclasses import dataclass, field
from types import FrameType

import numpy as np

from src.core.labels import MUSCLES

log = logging.getLogger(__name__)


class RigError(RuntimeError):
    """A rig refused a command or failed; the rig has been vented when this is raised."""


@dataclass
class Frame:
    """One capture. `image` is the feedback image (what a controller sees, after any perturbation).

    Sim-only ground truth (None on hardware):
      labels       HxW uint8 label map of `image` (see `src.core.labels`), in the same pixel frame
      backbone_mm  (P, 3) backbone points from base to tip in world mm (z up, camera along +y)
    """

    image: np.ndarray
    volts: np.ndarray
    labels: np.ndarray | None = None
    backbone_mm: np.ndarray | None = None
    views: dict[str, np.ndarray] = field(default_factory=dict)
    view_labels: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def tip_mm(self) -> np.ndarray | None:
        return None if self.backbone_mm is None else self.backbone_mm[-1]


class Rig(ABC):
    """A robot of `n_modules` modules × 3 muscles, commanded in volts in [0, v_max]."""

    def __init__(self, n_modules: int, v_max: float = 5.0, frames_per_capture: int = 1) -> None:
        if not 1 <= int(n_modules) <= 5:
            raise ValueError(f"n_modules must be 1..5, got {n_modules!r}")
        if isinstance(frames_per_capture, bool) or not isinstance(frames_per_capture, int) or frames_per_capture < 1:
            raise ValueError(f"frames_per_capture must be an integer >= 1, got {frames_per_capture!r}")
        self.n_modules = int(n_modules)
        self.v_max = float(v_max)
        self.frames_per_capture = frames_per_capture
        self.volts = np.zeros((self.n_modules, 3))
        self._previous_sigterm = None

    # --- what a concrete rig provides -------------------------------------------------------
    @abstractmethod
    def _send(self, volts: np.ndarray) -> None:
        """Put already validated and clipped (n_modules, 3) voltages on the actuators."""

    @abstractmethod
    def settle(self) -> None:
        """Wait until the robot is at rest under the last applied voltages."""

    @abstractmethod
    def capture(self) -> Frame:
        """Capture the current image, the mean of `frames_per_capture` camera frames (and, on the sim,
        ground truth). The robot is at rest, so averaging k frames only divides the sensor noise by √k."""

    def _close(self) -> None:
        """Release devices. Called after the final vent."""

    def reseed(self, seed: int | list[int]) -> None:
        """Restart any simulated randomness (sensor noise); real cameras bring their own."""

    # --- the safe public surface ------------------------------------------------------------
    def validate(self, volts: np.ndarray | list) -> np.ndarray:
        """Return `volts` as a clipped (n_modules, 3) array, or vent and raise on bad input."""
        v = np.asarray(volts, dtype=float)
        if v.size != 3 * self.n_modules:
            self.vent()
            raise RigError(
                f"expected {3 * self.n_modules} voltages ({self.n_modules} modules x 3 muscles), "
                f"got shape {v.shape}; rig vented"
            )
        v = v.reshape(self.n_modules, 3)
        bad = np.argwhere(~np.isfinite(v))
        if len(bad):
            m, c = bad[0]
            self.vent()
            raise RigError(
                f"non-finite voltage {v[m, c]!r} for module {m + 1} muscle {MUSCLES[c]}; rig vented"
            )
        clipped = np.clip(v, 0.0, self.v_max)
        if not np.array_equal(clipped, v):
            log.debug("clipped %d voltages to [0, %.1f]", int((clipped != v).sum()), self.v_max)
        return clipped

    def apply(self, volts: np.ndarray | list) -> np.ndarray:
        """Validate, clip and send voltages; returns what was applied."""
        v = self.validate(volts)
        self._send(v)
        self.volts = v
        return v

    def step(self, volts: np.ndarray | list) -> Frame:
        """apply → settle → capture, the control-loop primitive."""
        self.apply(volts)
        self.settle()
        return self.capture()

    def vent(self) -> None:
        """All muscles to 0 V. A Ctrl-C or SIGTERM that comes meanwhile waits until the vent is sent (a second
        Ctrl-C while the first one's vent is on the wire must not leave the robot pressurized), then raises."""
        zeros = np.zeros((self.n_modules, 3))
        stop = None
        with _signals_deferred():
            try:
                self._send(zeros)
            except (KeyboardInterrupt, SystemExit) as e:  # arrived just before the signals were held back
                stop = e
                self._send(zeros)
            self.volts = zeros
        if stop is not None:
            raise stop

    def close(self) -> None:
        try:
            self.vent()
        finally:
            self._close()

    # --- context manager: vent on every exit path --------------------------------------------
    def __enter__(self) -> Rig:
        if threading.current_thread() is threading.main_thread():
            self._previous_sigterm = signal.signal(signal.SIGTERM, raise_on_sigterm)
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            self.close()
        finally:
            if self._previous_sigterm is not None:
                signal.signal(signal.SIGTERM, self._previous_sigterm)
                self._previous_sigterm = None


@contextlib.contextmanager
def _signals_deferred() -> Iterator[None]:
    """SIGINT and SIGTERM are noted, not acted on, until the block ends; then the handler they would have met
    runs. (Python-level: blocking the signals at the OS would not do, as another thread may receive them.)"""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    previous = {s: signal.signal(s, lambda signum, frame: caught.append(signum)) for s in (signal.SIGINT,
                                                                                        signal.SIGTERM)}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, signal.SIG_DFL if handler is None else handler)  # None: not set from Python
        if caught:
            handler = previous[caught[0]]
            if callable(handler):
                handler(caught[0], None)
            elif handler == signal.SIG_DFL:
                signal.raise_signal(caught[0])


def raise_on_sigterm(signum: int, frame: FrameType | None) -> None:
    """A SIGTERM handler: SystemExit(143), so `with rig:` (and the runner's record of a stop) unwinds and vents,
    like Ctrl-C does."""
    raise SystemExit(128 + signum)
