from __future__ import annotations

import numpy as np
import pytest

from src.config import load_rig_config
from src.rig.base import Frame, Rig


@pytest.fixture(scope="session")
def rig_cfg() -> dict:
    return load_rig_config("sim")


@pytest.fixture(scope="session")
def clean_cfg() -> dict:
    """The sim without sensor noise, for pixel-exact comparisons."""
    return load_rig_config("sim", ["scene.noise_std=0"])


class RecordingRig(Rig):
    """A rig that records every command it is sent (the wire, for interface tests)."""

    def __init__(self, n_modules: int = 2) -> None:
        super().__init__(n_modules)
        self.sent: list[np.ndarray] = []
        self.closed = False

    def _send(self, volts: np.ndarray) -> None:
        self.sent.append(volts.copy())

    def settle(self) -> None:
        pass

    def capture(self) -> Frame:
        return Frame(image=np.zeros((4, 4, 3), np.uint8), volts=self.volts.copy())

    def _close(self) -> None:
        self.closed = True


@pytest.fixture
def recording_rig() -> RecordingRig:
    return RecordingRig()
