"""Rigs: one `Rig` interface (src.rig.base), a MuJoCo simulation (src.rig.sim), the real robot."""

from __future__ import annotations

from src.rig.base import Frame, Rig, RigError

__all__ = ["Frame", "Rig", "RigError", "make_rig"]


def make_rig(rig_cfg: dict, n_modules: int) -> Rig:
    """The rig a composed `conf/rig/*.yaml` describes (its `kind` picks the implementation)."""
    kind = rig_cfg.get("kind")
    if kind == "sim":
        from src.rig.sim import SimRig

        return SimRig(rig_cfg, n_modules)
    if kind in ("hardware", "emulated"):
        from src.rig.hardware import make_hardware_rig

        return make_hardware_rig(rig_cfg, n_modules)
    raise ValueError(f"rig config: unknown kind {kind!r} (expected sim, hardware or emulated)")
