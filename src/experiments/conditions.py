"""Conditions (nominal, dimmer light, payload, ...) and the rigs they run on: one robot on the frame at a time."""

from __future__ import annotations

from collections.abc import Callable

from src.config import deep_merge
from src.rig import Rig
from src.rig.feedback import WarpedFeedback

NOMINAL = "nominal"
RESTORE_NOMINAL = "Restore the nominal set-up (normal light, nothing added to the scene or the robot)."
CONDITION_KEYS = {"scene", "physics", "instructions"}
SIDE_CAMERA_RIGS = ("sim", "emulated")  # the hardware rig has one webcam so far


def condition_rig_config(rig_cfg: dict, condition: dict) -> tuple[dict, dict | None]:
    """(rig config under `condition`, feedback affine to apply in software or None)."""
    changes = {k: condition[k] for k in ("scene", "physics") if condition.get(k)}
    kind = rig_cfg["kind"]
    if kind == "sim":
        return deep_merge(rig_cfg, changes), None
    if kind == "emulated":  # the emulated board drives a sim: the scene is the sim's
        return {**rig_cfg, "sim": deep_merge(rig_cfg["sim"], changes)}, None
    # the physical rig: the operator sets the scene up; only the image transform can be done here
    return rig_cfg, (changes.get("scene") or {}).get("feedback_affine")


def condition_feedback_affine(rig_cfg: dict, condition: dict) -> dict | None:
    """The affine that `condition` applies to the feedback image (in the sim's camera or in software), or None."""
    cfg, software = condition_rig_config(rig_cfg, condition)
    scene = (cfg["sim"] if cfg["kind"] == "emulated" else cfg).get("scene") or {}
    return software or scene.get("feedback_affine")


def scene_only(condition: dict) -> bool:
    """Whether `condition` changes only what the camera sees (not the robot): then the target shape is unchanged."""
    return bool(condition.get("scene")) and not condition.get("physics")


class RigPool:
    """One robot on the frame at a time: the rig for (N, condition), reopened when that changes.

    On the physical rig the operator is asked to mount the robot and set up each condition.
    """

    def __init__(self, rig_cfg: dict, conditions: dict, factory: Callable[[dict, int], Rig]) -> None:
        self.rig_cfg, self.conditions, self.factory = rig_cfg, conditions, factory
        self.physical = rig_cfg["kind"] == "hardware"
        self.key: tuple | None = None
        self.condition: str | None = None
        self.rig: Rig | None = None

    def get(self, n: int, condition: str) -> Rig:
        cfg, affine = condition_rig_config(self.rig_cfg, self.conditions[condition] or {})
        key = (n, None if self.physical else condition)
        if key != self.key:
            self.close()
            if self.physical:
                input(f"Mount the {n}-module robot on the frame, then press Enter ")
            self.rig = self.factory(cfg, n).__enter__()
            self.key = key
        if self.physical and condition != self.condition:
            self._ask_for_set_up(condition)
        self.condition = condition
        return WarpedFeedback(self.rig, affine) if affine else self.rig

    def _ask_for_set_up(self, condition: str) -> None:
        """Undo the last condition's set-up before the next one's: set-ups would otherwise pile up."""
        text = []
        if self.condition not in (None, NOMINAL):
            text.append(RESTORE_NOMINAL)
        if condition != NOMINAL and (self.conditions[condition] or {}).get("instructions"):
            text.append(self.conditions[condition]["instructions"])
        if text:
            self.rig.vent()  # the operator works at the frame: nothing pressurised meanwhile
            input(f"[{condition}] {' Then: '.join(text)} Press Enter when ready ")

    def close(self) -> None:
        rig, self.rig, self.key = self.rig, None, None
        if rig is not None:
            rig.__exit__(None, None, None)  # vents and closes


def with_side_view(cfg: dict) -> dict:
    """The config with the rig's side camera on (a two-view variant runs): every variant sees the same rig."""
    kind = cfg["rig"]["kind"]
    if kind == "sim":
        return deep_merge(cfg, {"rig": {"camera": {"side_view": True}}})
    if kind == "emulated":
        return deep_merge(cfg, {"rig": {"sim": {"camera": {"side_view": True}}}})
    raise ValueError(f"a two-view controller (ours_2view) needs a second camera; rig={kind} has none yet: run the "
                     "experiment without that variant")
