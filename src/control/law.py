"""The control law every learned variant shares: the paper's first-order update toward the estimate."""

from __future__ import annotations

import numpy as np


def control_update(volts: np.ndarray, v_hat: np.ndarray, gain: float, v_max: float) -> np.ndarray:
    """v ← clip(v + K (v̂ − v), 0, V_max); a non-finite estimate holds that muscle's voltage."""
    volts, v_hat = np.asarray(volts, float), np.asarray(v_hat, float)
    v_hat = np.where(np.isfinite(v_hat), v_hat, volts)
    return np.clip(volts + gain * (v_hat - volts), 0.0, v_max)
