"""A closed-loop correction of the learned step: a per-module secant servo on what each step did.

The learned controllers read each module alone, so in a chain they settle where the network's reading says
"arrived" while the image still differs from the target (a biased fixed point). The servo does not trust that
reading where the image can judge it. Per module it keeps the mask features s (per channel: centroid x, y and
√area, in image pixels, measured in the module's own patch frame) and the voltages v of every step, and fits
the module's sensitivity J = ds/dv (features × 3) to the changes it has seen: a ridge least squares over the
step pairs, recent ones weighted most (`forget`), so it follows the chain as it bends. The first steps are
the network's alone (`after_steps`): they move far and fast, and they are what J is fitted to. Steps toward one
target all point much the same way, which would leave J unknown across that direction, so each of them also
moves one muscle per module by `excite_v` (a different one each step: persistent excitation). From then on
each module's step is

    Δv = −λ (JᵀJ + μI)⁻¹ Jᵀ (s − s*)  +  μ (JᵀJ + μI)⁻¹ Δv_net,        μ = visible_px_per_v²

In the directions the image shows (a singular value of J well above √μ px per V) the servo's step drives the
feature error to zero; in those it hardly shows (a bend toward or away from a front camera) the network's
step passes unchanged, so its prior keeps what the image cannot correct. A step that made the feature error
grow halves λ for the next one (down to λ/8); one that shrank it restores λ. Each muscle's change is limited
to `max_step_v` and the command stays within [0, V_max].
"""

from __future__ import annotations

import numpy as np

N_FEATURES = 3  # per channel: centroid x, centroid y, sqrt(area)


def patch_features(masks: np.ndarray, px_per_patch_px: np.ndarray) -> np.ndarray:
    """(N, C·3) features of (N, C, S, S) masks, in image pixels (`px_per_patch_px`: (N,)); NaN for an empty one."""
    n, c, size = masks.shape[0], masks.shape[1], masks.shape[-1]
    coords = np.arange(size) + 0.5
    scale = np.asarray(px_per_patch_px, float)[:, None]
    area = masks.sum((2, 3)).astype(float)  # (N, C)
    with np.errstate(invalid="ignore", divide="ignore"):
        x = scale * (masks.sum(2) @ coords) / area  # column sums weighted by x
        y = scale * (masks.sum(3) @ coords) / area
    feats = np.stack([x, y, scale * np.sqrt(area)], -1)
    feats[area == 0] = np.nan
    return feats.reshape(n, c * N_FEATURES)


def fit_sensitivity(ds: np.ndarray, dv: np.ndarray, weights: np.ndarray, ridge: float = 1e-3) -> np.ndarray:
    """J (F, 3) with ds ≈ J dv over the pairs (ds: (T, F), NaN where a feature was missing; dv: (T, 3)), each
    feature row its own weighted ridge fit over the pairs where it was seen; rows seen in none are NaN."""
    jac = np.full((ds.shape[1], dv.shape[1]), np.nan)
    for r in range(ds.shape[1]):
        ok = np.isfinite(ds[:, r])
        if not ok.any():
            continue
        w, x, y = weights[ok], dv[ok], ds[ok, r]
        gram = (x * w[:, None]).T @ x
        jac[r] = np.linalg.solve(gram + ridge * (np.trace(gram) + 1e-9) * np.eye(dv.shape[1]), (x * w[:, None]).T @ y)
    return jac


class SecantServo:
    """The correction one controller applies after its network's step (see the module docstring)."""

    def __init__(self, v_max: float, *, after_steps: int = 3, gain: float = 0.5, visible_px_per_v: float = 2.0,
                 max_step_v: float = 1.5, forget: float = 0.5, excite_v: float = 0.5, name: str = "") -> None:
        checks = {"after_steps": after_steps >= 1 and float(after_steps).is_integer(), "gain": 0 < gain <= 1,
                  "visible_px_per_v": visible_px_per_v > 0, "max_step_v": 0 < max_step_v <= v_max,
                  "forget": 0 < forget <= 1, "excite_v": 0 <= excite_v <= v_max / 2}
        for key, ok in checks.items():
            if not ok:
                raise ValueError(f"controller {name!r}: servo.{key} = {locals()[key]!r} is out of range "
                                 "(after_steps ≥ 1, gain and forget in (0, 1], visible_px_per_v > 0, "
                                 f"max_step_v in (0, V_max = {v_max}], excite_v in [0, V_max / 2])")
        self.v_max, self.after_steps, self.gain, self.mu = float(v_max), int(after_steps), float(gain), \
            float(visible_px_per_v) ** 2
        self.max_step_v, self.forget, self.excite_v = float(max_step_v), float(forget), float(excite_v)
        self.reset()

    def reset(self) -> None:
        """A new target: nothing seen yet."""
        self.history: list[tuple[np.ndarray, np.ndarray]] = []  # (features (N, F), volts (N, 3)) per step
        self.scale, self.last_error = 1.0, None

    def step(self, features: np.ndarray, target_features: np.ndarray, volts: np.ndarray,
             net_volts: np.ndarray) -> np.ndarray:
        """The next command, given this step's features, the target's, the volts applied and the network's command."""
        volts, net_volts = np.asarray(volts, float), np.asarray(net_volts, float)
        self.history.append((np.asarray(features, float), volts.copy()))
        if len(self.history) <= self.after_steps:
            return self._excited(net_volts, len(self.history) - 1)
        error = features - target_features  # (N, F)
        size = float(np.nansum(error ** 2))
        if self.last_error is not None:
            self.scale = max(self.scale / 2, 1 / 8) if size > self.last_error else 1.0
        self.last_error = size
        feats = np.stack([f for f, _ in self.history])  # (T+1, N, F)
        vs = np.stack([v for _, v in self.history])  # (T+1, N, 3)
        ds, dv = np.diff(feats, axis=0), np.diff(vs, axis=0)
        age = np.arange(len(ds))[::-1]
        weights = self.forget ** age
        out = net_volts.copy()
        for i in range(volts.shape[0]):
            moved = np.linalg.norm(dv[:, i], axis=1) > 1e-6
            if not moved.any():
                continue
            jac = fit_sensitivity(ds[moved, i], dv[moved, i], weights[moved])
            rows = np.isfinite(error[i]) & np.isfinite(jac).all(1)
            jv, ev = jac[rows], error[i, rows]
            a = jv.T @ jv + self.mu * np.eye(3)
            servo = -self.gain * self.scale * np.linalg.solve(a, jv.T @ ev)
            prior = self.mu * np.linalg.solve(a, net_volts[i] - volts[i])
            out[i] = volts[i] + np.clip(servo + prior, -self.max_step_v, self.max_step_v)
        return np.clip(out, 0.0, self.v_max)

    def _excited(self, net_volts: np.ndarray, step: int) -> np.ndarray:
        """The network's command with muscle (step + module) mod 3 of each module moved by excite_v, toward the
        middle of [0, V_max] so it is never clipped away."""
        out = net_volts.copy()
        for i in range(len(out)):
            m = (step + i) % 3
            out[i, m] += self.excite_v if out[i, m] <= self.v_max / 2 else -self.excite_v
        return out
