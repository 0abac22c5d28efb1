"""The baseline: model-free image-based visual servoing with an online-estimated Jacobian.

Features s (per module, per muscle: mask centroid x, y and sqrt(area), in image pixels) come from the
same perception as the paper's controller. The Jacobian J = ds/dv is measured once by probing each
muscle in turn (3N extra captures), then refined every step with Broyden's rank-one update
J ← J + (Δs − J Δv) Δvᵀ / (Δvᵀ Δv). The step is damped least squares,
Δv = −λ (JᵀJ + μI)⁻¹ Jᵀ (s − s*), limited per muscle and clipped to [0, V_max]. A feature whose mask
is missing in either image is left out of the error and of the update.
"""

from __future__ import annotations

import time

import numpy as np

from src.control.controller import StepResult, TargetError, VisualController, _ms, image_px_per_patch_px
from src.control.perception import FramePerception
from src.control.servo import patch_features
from src.perception.pipeline import Observation
from src.rig.base import Frame, Rig

FEATURES = ("x_px", "y_px", "sqrt_area_px")


def mask_features(obs: Observation) -> np.ndarray:
    """(N, 3 muscles, 3 features) in image pixels; NaN where a channel is missing: the servo's patch features
    (src/control/servo.py) moved from each module's window into the image."""
    windows = np.asarray(obs.windows, float).reshape(-1, 3)
    out = patch_features(obs.masks, image_px_per_patch_px(obs)).reshape(obs.n_modules, 3, len(FEATURES))
    out[..., 0] += windows[:, :1]
    out[..., 1] += windows[:, 1:2]
    out[~obs.found] = np.nan
    return out


class BroydenIBVS(VisualController):
    def __init__(self, perception: FramePerception, v_max: float, *, gain: float = 0.5, probe_v: float = 2.0,
                 damping: float = 1.0, max_step_v: float = 1.5, name: str = "") -> None:
        super().__init__(perception, v_max, name)
        for key, value in (("gain", gain), ("probe_v", probe_v), ("max_step_v", max_step_v)):
            if not 0.0 < float(value) <= v_max:
                raise ValueError(f"controller {name!r}: {key} = {value} must be in (0, V_max = {v_max}]")
        if not float(damping) > 0:
            raise ValueError(f"controller {name!r}: damping = {damping} must be > 0")
        self.gain, self.probe_v, self.damping, self.max_step_v = float(gain), float(probe_v), float(damping), \
            float(max_step_v)
        self.jacobian: np.ndarray | None = None
        self._previous: tuple[np.ndarray, np.ndarray] | None = None  # (s, v) at the last step

    def _on_target(self, obs: Observation) -> None:
        self.s_star = mask_features(obs).reshape(-1)
        self.jacobian, self._previous = None, None

    def prepare(self, rig: Rig, frame: Frame, volts: np.ndarray) -> int:
        """Finite differences: each muscle alone moved by ±probe_v from `volts`, one capture each."""
        obs = self.perception.observe(frame, self.target.n_modules)
        if obs.n_modules != self.target.n_modules:
            raise TargetError(f"probe: the image shows {obs.n_modules} modules, the target {self.target.n_modules}")
        s0 = mask_features(obs).reshape(-1)
        v0 = np.asarray(volts, float).reshape(-1)
        jac = np.zeros((s0.size, v0.size))
        for j in range(v0.size):
            up, down = self.v_max - v0[j], v0[j]  # a probe past 0 or V_max would be clipped, its dv wrong
            dv = self.probe_v if up >= self.probe_v else -self.probe_v if down >= self.probe_v else \
                (up if up >= down else -down)
            v = v0.copy()
            v[j] += dv
            probe = self.perception.observe(rig.step(v.reshape(-1, 3)), self.target.n_modules)
            if probe.n_modules == obs.n_modules:  # a probe image with another count teaches nothing
                col = (mask_features(probe).reshape(-1) - s0) / dv
                jac[:, j] = np.where(np.isfinite(col), col, 0.0)
        self.jacobian, self._previous = jac, (s0, v0)
        return v0.size

    def step(self, frame: Frame, volts: np.ndarray, last: bool = False) -> StepResult:
        volts = np.asarray(volts, float)
        obs, skipped, perception_ms = self._observe(frame, volts)
        if skipped is not None:
            return skipped
        if self.jacobian is None:
            raise RuntimeError(f"controller {self.name!r}: prepare() (the Jacobian probe) before step()")
        t0 = time.perf_counter()
        s, v = mask_features(obs).reshape(-1), volts.reshape(-1)
        if self._previous is not None:
            ds, dv = s - self._previous[0], v - self._previous[1]
            rows = np.isfinite(ds)
            if dv @ dv > 1e-9 and rows.any():
                jac = self.jacobian
                jac[rows] += np.outer(ds[rows] - jac[rows] @ dv, dv) / (dv @ dv)
        error = s - self.s_star
        valid = np.isfinite(error)
        jv = self.jacobian[valid]
        step = -self.gain * np.linalg.solve(jv.T @ jv + self.damping * np.eye(v.size), jv.T @ error[valid])
        new = np.clip(v + np.clip(step, -self.max_step_v, self.max_step_v), 0.0, self.v_max).reshape(volts.shape)
        self._previous = (s, v)
        compute_ms = _ms(t0)
        timing = {"perception_ms": perception_ms, "predict_ms": compute_ms,
                  "compute_ms": round(perception_ms + compute_ms, 2)}
        return StepResult(new, n_detected=obs.n_modules, found=obs.found, filled=np.zeros_like(obs.found),
                          timing_ms=timing)
