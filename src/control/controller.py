"""Controllers that turn (current frame, current volts) into the next command, given a target frame.

`WholeBodyController` is the paper's (SPEC §4): perception → actuator masks → (optional) mask
reconstruction → one batched voltage-predictor pass for all modules → v ← clip(v + K(v̂ − v), 0, V_max)
(K constant, or falling over the run with `gain_decay_steps`).
The target frame is perceived once, in `set_target`. A step whose image shows a different number of
modules than the target is skipped: the command stays what it was (the loop decides when to give up).
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import cv2
import numpy as np

from src.control.backtrack import StepBacktrack, silhouette_discrepancy
from src.control.law import control_update
from src.control.perception import FramePerception
from src.control.servo import SecantServo, patch_features
from src.core.labels import MUSCLES
from src.learning.models import MaskFiller, VoltageEstimator
from src.perception.frames import FrameConfig
from src.perception.pipeline import Observation
from src.rig.base import Frame, Rig


class TargetError(ValueError):
    """The target cannot be controlled toward (no modules found, or not the robot's module count)."""


@dataclass
class StepResult:
    """One control step's outcome. `volts` is the next command, always within [0, V_max]."""

    volts: np.ndarray
    skipped: bool = False
    reason: str = ""
    n_detected: int = 0
    v_hat: np.ndarray | None = None
    found: np.ndarray | None = None  # (N, 3) channels the perception formed
    filled: np.ndarray | None = None  # (N, 3) channels the reconstructor filled in
    discrepancy: float | None = None  # how far the robot's outline lies from the target's (a judging controller)
    taken_back: bool = False  # the image was worse than the best seen, so this command restarts from there
    timing_ms: dict = field(default_factory=dict)


def _ms(t0: float) -> float:
    return round(1000.0 * (time.perf_counter() - t0), 2)


class VisualController(ABC):
    """Shared by every controller: perceive the target once, then one step per control period."""

    def __init__(self, perception: FramePerception, v_max: float, name: str = "") -> None:
        self.perception, self.v_max, self.name = perception, float(v_max), name
        self.target: Observation | None = None

    def set_target(self, frame: Frame, n_modules: int | None = None,
                   observation: Observation | None = None) -> Observation:
        """Perceive the target image (or take its `observation`, made by this perception); `n_modules`: the
        robot's, when known."""
        obs = self.perception.observe(frame, n_modules) if observation is None else observation
        if obs.n_modules == 0:
            raise TargetError("target image: no modules detected")
        if n_modules is not None and obs.n_modules != n_modules:
            raise TargetError(f"target image: {obs.n_modules} modules detected, the robot has {n_modules}")
        self.target = obs
        self._on_target(obs)
        return obs

    def _on_target(self, obs: Observation) -> None:
        """Hook for controllers that precompute something from the target."""

    def prepare(self, rig: Rig, frame: Frame, volts: np.ndarray) -> int:
        """Run before the first step with the rig at `volts` showing `frame`; returns extra captures used."""
        return 0

    def _observe(self, frame: Frame, volts: np.ndarray) -> tuple[Observation | None, StepResult | None, float]:
        """The current observation, or a skipped step when the module count differs from the target's."""
        if self.target is None:
            raise RuntimeError(f"controller {self.name!r}: set_target() before step()")
        t0 = time.perf_counter()
        obs = self.perception.observe(frame, self.target.n_modules)
        perception_ms = _ms(t0)
        if obs.n_modules != self.target.n_modules:
            skipped = StepResult(np.array(volts, float), skipped=True, n_detected=obs.n_modules,
                                 reason=f"the image shows {obs.n_modules} modules, the target {self.target.n_modules}",
                                 timing_ms={"perception_ms": perception_ms, "compute_ms": perception_ms})
            return None, skipped, perception_ms
        return obs, None, perception_ms

    @abstractmethod
    def step(self, frame: Frame, volts: np.ndarray, last: bool = False) -> StepResult:
        """The next command for the robot showing `frame` under `volts` ((N, 3)); `last`: the run's final command,
        after which the robot is only looked at."""


class WholeBodyController(VisualController):
    """The paper's controller: one voltage predictor shared by every module patch."""

    def __init__(self, perception: FramePerception, predictor: VoltageEstimator, *, filler: MaskFiller | None = None,
                 gain: float | None = None, v_max: float | None = None, drop_channel: int | None = None,
                 target_in_current_base: bool = False, null_step_weight: float = 0.0,
                 gain_decay_steps: float | None = None, servo: SecantServo | None = None,
                 backtrack: StepBacktrack | None = None, name: str = "") -> None:
        v_max = predictor.v_max if v_max is None else float(v_max)
        if abs(v_max - predictor.v_max) > 1e-9:
            raise ValueError(f"controller {name!r}: trained for V_max = {predictor.v_max} V, the rig's v_max is "
                             f"{v_max} V")
        if perception.patch.size != predictor.patch_size:
            raise ValueError(f"controller {name!r}: trained on {predictor.patch_size}-px patches, the perception "
                             f"cuts {perception.patch.size}-px patches")
        if filler is not None and abs(filler.v_max - v_max) > 1e-9:
            raise ValueError(f"controller {name!r}: reconstructor trained for V_max = {filler.v_max} V, not {v_max}")
        if filler is not None and filler.meta.get("frame") != predictor.meta.get("frame"):
            raise ValueError(f"controller {name!r}: its reconstructor was trained on masks in another frame "
                             f"({(filler.meta.get('frame') or {'kind': 'box'})['kind']}) than its voltage predictor "
                             f"({(predictor.meta.get('frame') or {'kind': 'box'})['kind']})")
        if drop_channel is not None and drop_channel not in range(3):
            raise ValueError(f"drop_channel must be 0..2 ({'/'.join(MUSCLES)}), got {drop_channel!r}")
        super().__init__(perception, v_max, name)
        self.predictor, self.filler, self.drop_channel = predictor, filler, drop_channel
        self.frame = FrameConfig.from_dict(predictor.meta.get("frame"))  # the frame it was trained in
        if perception.frame != self.frame:
            raise ValueError(f"controller {name!r}: trained on masks in the {self.frame.kind} frame "
                             f"({self.frame.as_dict()}), its perception cuts {perception.frame.as_dict()}")
        if target_in_current_base and self.frame.kind != "canonical":
            raise ValueError(f"controller {name!r}: target_in_current_base needs canonical frames (box patches keep "
                             "the image's orientation already)")
        self.target_in_current_base = bool(target_in_current_base)
        self.null_step_weight = float(null_step_weight)
        if not 0.0 <= self.null_step_weight <= 1.0:
            raise ValueError(f"controller {name!r}: null_step_weight = {null_step_weight} is outside [0, 1]")
        self.two_views = "side_frame" in predictor.meta  # the side view's module silhouettes: a 4th channel
        if self.two_views and not perception.uses_side:
            raise ValueError(f"controller {name!r} was trained with a side view: its perception needs the side "
                             "module segmenter")
        self.target_masks: np.ndarray | None = None
        self.gain = predictor.gain if gain is None else float(gain)
        if not 0.0 < self.gain <= 1.0:
            raise ValueError(f"controller {name!r}: gain K = {self.gain} is outside (0, 1]")
        # K_t = K / (1 + t / τ): near the target each reading is mostly sensor noise, and a falling gain averages
        # it out instead of chattering on it (a Robbins–Monro step size); None keeps K constant
        self.gain_decay_steps = None if gain_decay_steps is None else float(gain_decay_steps)
        if self.gain_decay_steps is not None and not self.gain_decay_steps > 0:
            raise ValueError(f"controller {name!r}: gain_decay_steps = {gain_decay_steps} must be > 0 (or null)")
        self.steps_taken = 0  # since the target was set
        self.servo = servo  # a closed-loop correction of the network's step (src/control/servo.py), or None
        if servo is not None and backtrack is not None:
            raise ValueError(f"controller {name!r}: servo and backtrack both correct the network's step; choose one")
        self.backtrack = backtrack  # step acceptance on the outline discrepancy (src/control/backtrack.py), or None

    def _on_target(self, obs: Observation) -> None:
        masks = obs.masks
        if self.two_views:
            if len(obs.side_masks) != obs.n_modules:
                raise TargetError(f"target image: the side view shows {len(obs.side_masks)} modules, the "
                                  f"front view {obs.n_modules}")
            masks = np.concatenate([masks, obs.side_masks], 1)
        self.target_masks = masks
        self.steps_taken = 0
        if self.servo is not None:
            self.servo.reset()
        if self.backtrack is not None:
            self.backtrack.reset()

    def step(self, frame: Frame, volts: np.ndarray, last: bool = False) -> StepResult:
        volts = np.asarray(volts, float)
        obs, skipped, perception_ms = self._observe(frame, volts)
        if skipped is not None:
            return skipped
        masks, found = obs.masks, obs.found
        if self.drop_channel is not None:  # the mask-loss experiment: this channel never arrives
            masks, found = masks.copy(), found.copy()
            masks[:, self.drop_channel] = False
            found[:, self.drop_channel] = False
        t0 = time.perf_counter()
        filled = np.zeros_like(found)
        if self.filler is not None and not found.all():
            masks, filled = self.filler.fill(masks, found, volts)
        reconstruct_ms = _ms(t0)
        t0 = time.perf_counter()
        if self.two_views:
            if len(obs.side_masks) != obs.n_modules:
                return StepResult(volts.copy(), skipped=True, n_detected=obs.n_modules,
                                  reason=f"the side view shows {len(obs.side_masks)} modules, the front view "
                                         f"{obs.n_modules}", timing_ms={"perception_ms": perception_ms,
                                                                        "compute_ms": perception_ms})
            masks = np.concatenate([masks, obs.side_masks], 1)
        target = self.target_masks
        if self.target_in_current_base:
            target = target.copy()
            target[:, :3] = rebase_target(target[:, :3], self.target.matrices, obs.matrices, self.frame.base_y)
        gain = self.gain if self.gain_decay_steps is None else \
            self.gain / (1.0 + self.steps_taken / self.gain_decay_steps)
        self.steps_taken += 1
        discrepancy = None if self.backtrack is None else \
            silhouette_discrepancy(obs.module_masks, self.target.module_masks)
        taken_back = self.backtrack is not None and self.backtrack.worse(discrepancy)
        if taken_back:  # the previous step made the image worse: no reading of it, restart from the best state
            v_hat, new = self.backtrack.best.v_hat, self.backtrack.take_back(last)
        else:
            if self.null_step_weight > 0.0:
                v_hat = self._step_minus_null_step(masks, target, volts)
            else:
                v_hat = self.predictor.estimate(masks, target, volts)  # all modules in one batch
            if self.backtrack is not None:
                new = self.backtrack.accept(discrepancy, volts, v_hat, gain, last)
            else:
                new = control_update(volts, v_hat, gain, self.v_max)
        if self.servo is not None:
            scale = image_px_per_patch_px(obs)
            new = self.servo.step(patch_features(masks, scale), patch_features(target, scale), volts, new)
        predict_ms = _ms(t0)
        timing = {"perception_ms": perception_ms, "reconstruct_ms": reconstruct_ms, "predict_ms": predict_ms,
                  "compute_ms": round(perception_ms + reconstruct_ms + predict_ms, 2)}
        return StepResult(new, n_detected=obs.n_modules, v_hat=v_hat, found=found, filled=filled,
                          discrepancy=discrepancy, taken_back=taken_back, timing_ms=timing)

    def _step_minus_null_step(self, masks: np.ndarray, target: np.ndarray, volts: np.ndarray) -> np.ndarray:
        """v̂ = v + step toward the target − w · step toward the current masks themselves (one batch of 2N).

        A consistent reading asks for no step toward the image it already sees. In a chain it does: a
        module on a base tilted in depth looks like no single-module posture, and the network's reading
        of it is biased (`scripts.fixed_point`: started at the target's voltages, module 2
        of `backward` walks 2–3 V away). The bias is in both readings alike, so their difference removes
        it (w = 1), and the target is a fixed point whatever the context. What the bias also did is hold
        directions the masks hardly show (depth) near the network's prior; w < 1 keeps part of that pull.
        """
        n = len(masks)
        both = self.predictor.estimate(np.concatenate([masks, masks]), np.concatenate([target, masks]),
                                       np.concatenate([volts, volts]))
        return both[:n] - self.null_step_weight * (both[n:] - volts)


def rebase_target(target: np.ndarray, target_mats: np.ndarray, current_mats: np.ndarray, base_y: float) -> np.ndarray:
    """Target patches (N, C, S, S) turned about their base point from the target's base angle to the current
    one's: as if cut with the current module's base line (`*_mats`: the image → patch affines).

    Canonical frames level each module on its own base, so module n would copy the target's bend relative to
    its base and keep whatever orientation error the modules above it leave. Measured in the current base,
    the target asks module n for the target's direction relative to the mount, so it makes up for that error
    (within its own bending range), the way the paper's axis-aligned box patches do implicitly. Directions
    are taken relative to module 1's base, which is the mount's line in each image: a camera rolled between
    the target and now turns every image direction alike and asks no module to turn (level mounts: the
    image's directions, unchanged).
    """
    out = np.zeros_like(target)
    size = target.shape[-1]
    q0 = np.array([size / 2.0, base_y * size])  # where canonical_matrix puts the base point
    mount = np.linalg.inv(_rotation(current_mats[0])) @ _rotation(target_mats[0])  # current mount → target's
    for i, (mt, mc) in enumerate(zip(target_mats, current_mats, strict=True)):
        # target patch → target image → (turned by the roll between the mounts) current image → current patch
        rot = _rotation(mc) @ np.linalg.inv(_rotation(mt)) @ mount
        warp = np.hstack([rot, (q0 - rot @ q0)[:, None]])
        for c in range(target.shape[1]):
            out[i, c] = cv2.warpAffine(target[i, c].astype(np.uint8), warp, (size, size), flags=cv2.INTER_NEAREST) > 0
    return out


def image_px_per_patch_px(obs: Observation) -> np.ndarray:
    """(N,) how many image pixels one patch pixel spans, per module (canonical frames: their affines' scale)."""
    if obs.matrices is not None:
        return 1.0 / np.hypot(obs.matrices[:, 0, 0], obs.matrices[:, 0, 1])
    return obs.windows[:, 2] / obs.masks.shape[-1]


def _rotation(mat: np.ndarray) -> np.ndarray:
    """The rotation part of an image → patch similarity transform."""
    return mat[:, :2] / np.hypot(mat[0, 0], mat[0, 1])
