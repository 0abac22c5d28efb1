"""One run, step by step: each step's metrics row written as it happens, then the run's summary."""

from __future__ import annotations

import math

import numpy as np

from src.control.loop import StepRecord
from src.experiments import metrics as M
from src.experiments.outputs import ExperimentOutputs
from src.experiments.plan import RunSpec
from src.experiments.targets import Target
from src.rig import Frame


class NonFiniteError(RuntimeError):
    """A controller asked for non-finite voltages: the run stops (the step before held the robot)."""


def _num(x: float | None, nd: int = 4) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), nd)


def _fmt(a: np.ndarray | None) -> str:
    return "" if a is None else ";".join(f"{v:.3f}" for v in np.asarray(a, float).reshape(-1))


class RunRecorder:
    """Turns each step of a run into a metrics row and writes it at once."""

    def __init__(self, spec: RunSpec, target: Target, outputs: ExperimentOutputs) -> None:
        self.spec, self.target, self.outputs = spec, target, outputs
        self.steps_csv = outputs.run_steps(spec.run_id)
        self.rows: list[dict] = []
        self.first_mse: float | None = None
        self.first_frame: Frame | None = None
        self.last_frame: Frame | None = None

    def __call__(self, rec: StepRecord) -> None:
        t, f, res = self.target.frame, rec.frame, rec.result
        mse = M.image_mse(t.image, f.image)
        if rec.step == 0:
            self.first_mse, self.first_frame = mse, f
            self.outputs.write_overlay(self.spec.run_id, "first", t, f)
        backbone = tip = tip_plane = tip_depth = None
        if t.backbone_mm is not None and f.backbone_mm is not None:
            backbone, tip = M.shape_errors_mm(t.backbone_mm, f.backbone_mm)
            tip_plane, tip_depth = M.tip_error_split_mm(t.backbone_mm, f.backbone_mm)
        ious = M.module_ious(t.labels, f.labels, self.spec.n_modules) if (
            t.labels is not None and f.labels is not None) else None
        timing = res.timing_ms if res is not None else {}
        row = {
            **self.spec.fields(), "step": rec.step, "skipped": int(bool(res and res.skipped)),
            "n_detected": res.n_detected if res is not None else "",
            "mse": _num(mse, 3), "nmse": _num(mse / self.first_mse if self.first_mse else math.nan, 5),
            "noise_floor_mse": _num(self.target.noise_mse, 3), "backbone_error_mm": _num(backbone, 2),
            "tip_error_mm": _num(tip, 2), "tip_error_plane_mm": _num(tip_plane, 2),
            "tip_error_depth_mm": _num(tip_depth, 2), "iou_mean": _num(float(np.mean(ious)) if ious else None),
            "iou_modules": _fmt(ious),
            "channels_found": "" if res is None or res.found is None else int(res.found.sum()),
            "channels_filled": "" if res is None or res.filled is None else int(res.filled.sum()),
            "discrepancy": "" if res is None else _num(res.discrepancy),
            "taken_back": "" if res is None else int(res.taken_back),
            "volts": _fmt(rec.volts), "v_hat": _fmt(res.v_hat if res is not None else None),
            **{k: timing.get(k, "") for k in ("perception_ms", "reconstruct_ms", "predict_ms", "compute_ms")},
            "rig_ms": rec.rig_ms,
        }
        self.steps_csv.append(row)
        self.outputs.steps.append(row)
        self.rows.append(row)
        self.last_frame = f
        if res is not None and res.v_hat is not None and not np.isfinite(res.v_hat).all():
            # control_update held the voltages; a controller that reads NaN once reads it every step
            raise NonFiniteError(f"step {rec.step}: controller {self.spec.variant!r} estimated non-finite "
                                 f"voltages ({_fmt(res.v_hat)}); run stopped, rig vented")

    def summary(self, status: str, error: str = "", probe_captures: int = 0, wall_s: float = 0.0,
                condition_mse: float | None = None, scene_nmse: float | None = None) -> dict:
        """`condition_mse`: the image MSE between the scored target and the target's own voltages under the run's
        condition (a perturbed scene or load), the lowest the image metric can go there. `scene_nmse`: the scored
        target's normalized MSE against the nominal one, the floor of an image metric kept against the latter."""
        rows = self.rows
        last = rows[-1] if rows else {}
        compute = [r["compute_ms"] for r in rows[1:] if r["compute_ms"] != "" and not r["skipped"]]
        noise = self.target.noise_mse
        t, f = self.target.frame, self.last_frame
        ends_plane = ends_depth = None
        if f is not None and t.backbone_mm is not None and f.backbone_mm is not None:
            ends_plane, ends_depth = M.module_end_errors_split_mm(t.backbone_mm, f.backbone_mm, self.spec.n_modules)
        return {
            **self.spec.fields(), "status": status, "error": error, "steps_done": max(len(rows) - 1, 0),
            "skipped_steps": sum(r["skipped"] for r in rows),
            "initial_mse": _num(self.first_mse, 3), "final_mse": last.get("mse"), "final_nmse": last.get("nmse"),
            "final_tip_error_mm": last.get("tip_error_mm"),
            "final_tip_error_plane_mm": last.get("tip_error_plane_mm"),
            "final_tip_error_depth_mm": last.get("tip_error_depth_mm"),
            "final_backbone_error_mm": last.get("backbone_error_mm"),
            "final_end_error_plane_mm": ends_plane, "final_end_error_depth_mm": ends_depth,
            "final_iou_mean": last.get("iou_mean"), "noise_floor_mse": _num(noise, 3),
            "noise_floor_nmse": _num(noise / self.first_mse if noise is not None and self.first_mse else None, 5),
            "condition_floor_nmse": _num(condition_mse / self.first_mse
                                         if condition_mse is not None and self.first_mse else None, 5),
            "scene_change_nmse": _num(scene_nmse, 5),
            "nmse_curve": [r["nmse"] for r in rows], "final_volts": last.get("volts", ""),
            "target_volts": _fmt(self.target.volts), "probe_captures": probe_captures,
            "compute_ms_mean": _num(float(np.mean(compute)) if compute else None, 1), "wall_s": round(wall_s, 2),
        }
