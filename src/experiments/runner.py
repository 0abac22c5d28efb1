"""Run one experiment (conf/exp/<name>.yaml) on the rig in use and write everything as it happens.

For each module count N: the robot goes to each target posture (hidden voltages, nominal scene) and
the target image is captured, twice for the noise floor. Then for each condition (nominal, dimmer
light, payload, ...), posture, trial and controller variant: vent, start from `initial_volts`, run
`steps` control steps. The controller always gets the nominal target; a condition that changes only the
scene (light, an object in view, a transform of the feedback image) is scored against the target pose
captured again (twice) under it, so the metric measures the shape and not the scene (`scored_target`).
The image metric's floor under a condition (`condition_floor_nmse`) is that capture's noise, or under a
load the target's own voltages, captured once more after the run. One run = one
(variant, condition, N, posture, trial). Its steps go to disk as
they are produced, then its summary, then MLflow (a child of the experiment's run). A run that ends
on a module-count mismatch, an unusable target or non-finite predicted voltages is recorded as failed and
the experiment goes on; anything else (Ctrl-C, SIGTERM, a rig fault, a failed write) stops the experiment with
the rig vented, metrics.json saying where (`interrupted`) and one line in the log.

The output folder is the experiment's own (src/experiments/outputs.py): a folder holding anything a run did
not write is refused before any model loads, and only a run's own names inside it are ever replaced.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import signal
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from src.config import deep_merge
from src.control import ModuleCountError, TargetError, VisualController, build_controller, run_episode
from src.control.loop import StepRecord, vent_quietly
from src.control.perception import MissingViewError
from src.core.labels import MUSCLES
from src.data.atomic import LoadError, first_line
from src.experiments import metrics as M
from src.experiments import plots
from src.experiments.outputs import ExperimentOutputs, safe_name
from src.experiments.targets import CUSTOM, Target, capture_target, image_frame, posture_volts, user_voltages
from src.rig import Frame, Rig, make_rig
from src.rig.base import raise_on_sigterm
from src.tracking import Run, mlflow_run

log = logging.getLogger("experiment")

NOMINAL = "nominal"
RESTORE_NOMINAL = "Restore the nominal set-up (normal light, nothing added to the scene or the robot)."
CONDITION_KEYS = {"scene", "physics", "instructions"}
EXP_KEYS = {"name", "title", "module_counts", "postures", "trials", "variants", "conditions", "mask_drop"}


class ExperimentError(RuntimeError):
    """The experiment finished but some runs failed (their errors are in metrics.json)."""


class NonFiniteError(RuntimeError):
    """A controller asked for non-finite voltages: the run stops (the step before held the robot)."""


@dataclass(frozen=True)
class RunSpec:
    variant: str
    condition: str
    n_modules: int
    posture: str
    trial: int

    @property
    def series(self) -> str:
        return self.variant if self.condition == NOMINAL else f"{self.variant}:{self.condition}"

    @property
    def run_id(self) -> str:
        return safe_name(f"{self.series}_n{self.n_modules}_{self.posture}_t{self.trial}")

    def fields(self) -> dict:
        return {"run": self.run_id, "series": self.series, **dataclasses.asdict(self)}


# --- configuration checks ------------------------------------------------------------------------
def _count(value: object) -> bool:
    """A positive integer (YAML's `true` is an int to Python, not a count)."""
    return isinstance(value, int) and not isinstance(value, bool) and value >= 1


def _path_value(cfg: dict, key: str, absent: str | None) -> None:
    """A path setting: a non-empty string; null only where it may be absent (`absent` says what null means)."""
    section, _, name = key.rpartition(".")
    value = (cfg[section] if section else cfg).get(name)
    if value is None and absent is not None:
        return
    if not isinstance(value, str) or not value.strip():
        hint = f"give a PATH or leave it null ({absent})" if absent is not None else "give a PATH"
        what = "not given" if value is None else "empty" if isinstance(value, str) else "not a path"
        raise ValueError(f"{key}: {what} ({value!r}); {hint}")


def validate(cfg: dict) -> None:
    """Fail early, naming the field, on anything a run would trip over later. An empty list or string is refused
    where a value is expected: only null (or a key not given) means absent."""
    exp = cfg["exp"]
    where = f"exp {exp.get('name')!r}"
    missing, unknown = EXP_KEYS - {"title"} - set(exp), set(exp) - EXP_KEYS
    if missing or unknown:
        raise ValueError(f"{where}: missing keys {sorted(missing)}, unknown keys {sorted(unknown)}")
    if not isinstance(exp["name"], str) or not safe_name(exp["name"]):
        raise ValueError(f"exp.name: expected a name, got {exp['name']!r}")
    if "title" in exp and exp["title"] is not None and (not isinstance(exp["title"], str) or not exp["title"].strip()):
        raise ValueError(f"{where}: title is empty ({exp['title']!r}); give one or leave it out")
    counts = exp["module_counts"]
    if not counts or any(isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 5 for n in counts):
        raise ValueError(f"{where}: module_counts must be 1..5, got {counts!r}")
    if not exp["postures"]:
        raise ValueError(f"{where}: postures is empty (name some of {sorted(cfg['postures'])})")
    for p in exp["postures"]:
        if p not in cfg["postures"]:
            raise ValueError(f"{where}: posture {p!r} is not in postures ({sorted(cfg['postures'])})")
    if not _count(exp["trials"]):
        raise ValueError(f"{where}: trials must be a positive integer, got {exp['trials']!r}")
    if not exp["variants"]:
        raise ValueError(f"{where}: no controller variants")
    chosen = cfg.get("variants")
    if chosen is not None and (isinstance(chosen, str) or not chosen or set(chosen) - set(exp["variants"])):
        what = "an empty list" if chosen in ([], "") else repr(chosen)
        raise ValueError(f"variants: {what}; name some of the variants of {where} ({sorted(exp['variants'])}) or "
                         "leave it null (all)")
    if NOMINAL not in (exp["conditions"] or {}):  # targets are captured, and every condition compared, there
        raise ValueError(f"{where}: conditions must include nominal: {{}} (got {sorted(exp['conditions'] or {})})")
    for name, cond in exp["conditions"].items():
        bad = set(cond or {}) - CONDITION_KEYS
        if bad:
            raise ValueError(f"{where}: condition {name!r} has unknown keys {sorted(bad)} "
                             f"(expected {sorted(CONDITION_KEYS)})")
        for key, value in (cond or {}).items():  # an empty change would run the condition as nominal, unsaid
            if value is not None and not value and value != 0:
                raise ValueError(f"{where}: conditions.{name}.{key} is empty ({value!r}); give it or leave it null")
    drop = exp["mask_drop"]
    if drop is not None and (not isinstance(drop, dict) or drop.get("channel") not in MUSCLES):
        raise ValueError(f"{where}: mask_drop must be null or {{channel: left|center|right}}, got {drop!r}")
    for key, ok in (("steps", _count), ("frames_per_capture", _count), ("max_skipped_steps", _count),
                    ("initial_volts", lambda v: isinstance(v, int | float) and 0 <= v <= float(cfg["rig"]["v_max"])),
                    ("perception", lambda v: v in (None, "learned", "oracle"))):
        if not ok(cfg[key]):
            raise ValueError(f"{key}: invalid value {cfg[key]!r}")
    _path_value(cfg, "models_dir", None)
    _path_value(cfg, "out_dir", f"reports/experiments/{exp['name']}/")
    target = cfg["target"]
    _path_value(cfg, "target.image", "the experiment's postures")
    _path_value(cfg, "target.labels", "no ground truth for the image")
    if target["voltages"] is not None:
        if isinstance(target["voltages"], list) and not target["voltages"]:
            raise ValueError("target.voltages: an empty list; give [[v_L, v_C, v_R], ...] (one triple per module "
                             "from the base) or leave it null (the experiment's postures)")
        user_voltages(target["voltages"], float(cfg["rig"]["v_max"]))  # its own checks, before any model loads
    if target["image"] is not None and target["voltages"] is not None:
        raise ValueError("target: give target.image or target.voltages, not both")
    if target.get("labels") is not None and target["image"] is None:
        raise ValueError("target.labels: the label map of target.image, which is null; give both or neither")


# --- rigs ----------------------------------------------------------------------------------------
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


def warp_frame(frame: Frame, affine: dict) -> Frame:
    """`frame` as a camera under the feedback affine shows it (image and, when present, labels)."""
    import cv2

    from src.rig.sim import feedback_affine_matrix

    h, w = frame.image.shape[:2]
    mat = feedback_affine_matrix(affine, w, h)
    image = cv2.warpAffine(frame.image, mat, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    labels = None if frame.labels is None else cv2.warpAffine(
        frame.labels, mat, (w, h), flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return dataclasses.replace(frame, image=image, labels=labels)


class WarpedFeedback(Rig):
    """The feedback-affine perturbation in software, for a camera that cannot do it (rig=hardware)."""

    def __init__(self, inner: Rig, affine: dict) -> None:
        super().__init__(inner.n_modules, inner.v_max, inner.frames_per_capture)  # the inner rig averages
        self.inner, self.affine = inner, affine

    def _send(self, volts: np.ndarray) -> None:
        self.inner.apply(volts)

    def settle(self) -> None:
        self.inner.settle()

    def capture(self) -> Frame:
        return warp_frame(self.inner.capture(), self.affine)

    def reseed(self, seed: int | list[int]) -> None:
        self.inner.reseed(seed)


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


# --- one run -------------------------------------------------------------------------------------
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
        return {
            **self.spec.fields(), "status": status, "error": error, "steps_done": max(len(rows) - 1, 0),
            "skipped_steps": sum(r["skipped"] for r in rows),
            "initial_mse": _num(self.first_mse, 3), "final_mse": last.get("mse"), "final_nmse": last.get("nmse"),
            "final_tip_error_mm": last.get("tip_error_mm"),
            "final_tip_error_plane_mm": last.get("tip_error_plane_mm"),
            "final_tip_error_depth_mm": last.get("tip_error_depth_mm"),
            "final_backbone_error_mm": last.get("backbone_error_mm"),
            "final_iou_mean": last.get("iou_mean"), "noise_floor_mse": _num(noise, 3),
            "noise_floor_nmse": _num(noise / self.first_mse if noise is not None and self.first_mse else None, 5),
            "condition_floor_nmse": _num(condition_mse / self.first_mse
                                         if condition_mse is not None and self.first_mse else None, 5),
            "scene_change_nmse": _num(scene_nmse, 5),
            "nmse_curve": [r["nmse"] for r in rows], "final_volts": last.get("volts", ""),
            "target_volts": _fmt(self.target.volts), "probe_captures": probe_captures,
            "compute_ms_mean": _num(float(np.mean(compute)) if compute else None, 1), "wall_s": round(wall_s, 2),
        }


def scored_target(rig: Rig, rig_cfg: dict, condition: dict, target: Target, seed: list[int]) -> Target:
    """What the runs under `condition` are scored against; the controller still gets `target` (the paper's set-up).

    Under a scene-only condition the metric compares the target pose as the run's camera shows it: captured again
    there (twice, for its noise floor), or for a target given as an image, which has no pose to go back to,
    transformed by the condition's feedback affine. Otherwise (nominal, a load) the shape to reach is the
    nominal target itself.
    """
    if not scene_only(condition):
        return target
    if target.volts is not None:
        return capture_target(rig, target.posture, target.volts, seed)
    affine = condition_feedback_affine(rig_cfg, condition)
    return target if affine is None else dataclasses.replace(target, frame=warp_frame(target.frame, affine))


def execute_run(spec: RunSpec, target: Target, controller: VisualController, rig: Rig, cfg: dict,
                outputs: ExperimentOutputs, seed: list[int], seen: dict | None = None,
                scored: Target | None = None) -> tuple[dict, list[dict]]:
    """One run; returns its summary and step rows. Failures of the run itself are recorded, not raised.

    `seen` caches target observations per (perception, target): each target image is perceived once.
    `scored`: the target the metric compares with (`scored_target`); by default `target`.
    """
    scored = scored or target
    recorder = RunRecorder(spec, scored, outputs)
    t0 = time.perf_counter()
    rig.vent()
    rig.reseed(seed)
    status, error, probes, condition_mse = "finished", "", 0, None
    try:
        key = (id(controller.perception), spec.n_modules, spec.posture)
        if seen is not None and key not in seen:
            seen[key] = controller.perception.observe(target.frame, spec.n_modules)
        controller.set_target(target.frame, spec.n_modules, seen.get(key) if seen is not None else None)
        episode = run_episode(rig, controller, int(cfg["steps"]), initial_volts=float(cfg["initial_volts"]),
                              max_skipped_steps=int(cfg["max_skipped_steps"]), on_step=recorder)
        probes = episode.probe_captures
        if scored is not target:  # captured again under the scene, twice: its floor there is its noise
            condition_mse = scored.noise_mse
        elif spec.condition != NOMINAL and target.volts is not None:
            # a load changes the shape at the target's own voltages, and an image metric cannot go below that:
            # measure it with the target's own voltages, after the run
            condition_mse = M.image_mse(scored.frame.image, rig.step(target.volts).image)
    except (ModuleCountError, TargetError, MissingViewError, NonFiniteError) as e:
        status, error = "failed", str(e)
        log.error("run %s failed: %s", spec.run_id, e)
    except BaseException as e:  # Ctrl-C, SIGTERM, a rig fault: keep a record, then stop the experiment
        vent_quietly(rig)  # before recording it: the pressure cannot wait, the summary can
        summary = recorder.summary("interrupted", _cause(e), wall_s=time.perf_counter() - t0)
        summary["interrupted_at_step"] = len(recorder.rows)  # the step under way (its rows hold the ones done)
        outputs.write_run_summary(spec.run_id, summary)
        raise
    finally:
        vent_quietly(rig)
    if recorder.last_frame is not None:
        outputs.write_overlay(spec.run_id, "final", scored.frame, recorder.last_frame)
    scene_nmse = None
    if scored is not target and recorder.first_frame is not None:  # both over the first step's MSE to the nominal
        first = M.image_mse(target.frame.image, recorder.first_frame.image)
        scene_nmse = M.image_mse(target.frame.image, scored.frame.image) / first if first else None
    summary = recorder.summary(status, error, probes, time.perf_counter() - t0, condition_mse, scene_nmse)
    outputs.write_run_summary(spec.run_id, summary)
    return summary, recorder.rows


# --- the experiment ------------------------------------------------------------------------------
class NoTracking:
    """Stands in for an MLflow run when tracking=false."""

    run_id = None

    def log_params(self, params: dict) -> None: ...

    def log_metrics(self, metrics: dict, step: int | None = None) -> None: ...

    def log_history(self, records: list[dict]) -> None: ...

    def log_artifact(self, path: str | Path, artifact_path: str | None = None) -> None: ...

    def set_tags(self, tags: dict) -> None: ...


def _tracking(enabled: bool, *args, **kwargs) -> contextlib.AbstractContextManager[Run | NoTracking]:
    return mlflow_run(*args, **kwargs) if enabled else contextlib.nullcontext(NoTracking())


# Sensor-noise streams. Each kind ends in its own tag word (7, 8, 9) and a camera's side stream appends 1 to its
# front one (`SimRig.reseed`), so no two streams coincide, whatever the trial or condition counts. (A tag also
# keeps the last word non-zero: numpy's SeedSequence ignores trailing zeros.)
def target_seed(seed: int, n: int, target_index: int) -> list[int]:
    """The noise streams of a target's capture: `target_index` is its place in `plan_targets` (N-major)."""
    return [seed, n, target_index, 7]


def scored_seed(seed: int, n: int, target_index: int, condition_index: int) -> list[int]:
    """The noise streams of a target captured again under a scene-only condition (`scored_target`)."""
    return [seed, n, target_index, 1 + condition_index, 8]


def run_seed(seed: int, n: int, target_index: int, trial: int, condition_index: int) -> list[int]:
    """The noise streams of one run (the sensor noise of its captures), given its target's place in the plan."""
    return [seed, n, target_index, trial, 1 + condition_index, 9]


def plan_targets(cfg: dict, controllers: dict[str, VisualController]) -> list[tuple[int, str, np.ndarray | None,
                                                                                  Frame | None]]:
    """(N, posture, hidden volts or None, target frame or None) for every target of the experiment."""
    exp, target, v_max = cfg["exp"], cfg["target"], float(cfg["rig"]["v_max"])
    if target["voltages"] is not None:
        volts = user_voltages(target["voltages"], v_max)
        return [(len(volts), CUSTOM, volts, None)]
    if target["image"] is not None:
        frame = image_frame(target["image"], target.get("labels"))
        camera = (cfg["rig"]["sim"] if cfg["rig"]["kind"] == "emulated" else cfg["rig"]).get("camera") or {}
        size = (camera.get("height"), camera.get("width"))
        if None not in size and frame.image.shape[:2] != size:
            raise TargetError(f"target.image {target['image']}: {frame.image.shape[1]}x{frame.image.shape[0]} px, "
                              f"but rig={cfg['rig']['kind']} captures {size[1]}x{size[0]}")
        first = next(iter(controllers.values()))
        n = first.perception.observe(frame).n_modules
        if not 1 <= n <= 5:
            raise TargetError(f"target.image {target['image']}: {n} modules detected (expected 1..5)")
        log.info("target.image %s: %d modules", target["image"], n)
        return [(n, CUSTOM, None, frame)]
    return [(n, p, posture_volts(cfg["postures"], p, n, v_max), None)
            for n in exp["module_counts"] for p in exp["postures"]]


def _track_run(parent: Run | NoTracking, enabled: bool, exp_name: str, summary: dict, rows: list[dict],
               outputs: ExperimentOutputs, cfg: dict) -> None:
    spec_tags = {k: summary[k] for k in ("variant", "condition", "n_modules", "posture", "trial", "series")}
    tags = {"exp": exp_name, "N": summary["n_modules"], "status": summary["status"], **spec_tags}
    name = f"{summary['series']} N={summary['n_modules']} {summary['posture']} t{summary['trial']}"
    with _tracking(enabled, f"experiments/{exp_name}", name, tags=tags, parent=parent) as run:
        run.log_params({**spec_tags, "steps": cfg["steps"], "rig": cfg["rig"]["kind"],
                        "frames_per_capture": cfg["frames_per_capture"],
                        "controller": cfg["exp"]["variants"][summary["variant"]],
                        "condition_config": cfg["exp"]["conditions"][summary["condition"]] or {}})
        keys = ("mse", "nmse", "backbone_error_mm", "tip_error_mm", "iou_mean", "skipped", "compute_ms")
        run.log_history([{"step": r["step"], **{k: r[k] for k in keys if isinstance(r[k], int | float)}}
                         for r in rows])
        finals = {k: summary[k] for k in ("final_nmse", "final_tip_error_mm", "final_backbone_error_mm",
                                          "final_iou_mean", "noise_floor_nmse", "condition_floor_nmse",
                                          "scene_change_nmse",
                                          "initial_mse")}
        run.log_metrics({k: v for k, v in finals.items() if v is not None}, step=summary["steps_done"])
        run_dir = outputs.run_dir(summary["run"])
        for name in ("overlay_first.png", "overlay_final.png", "steps.csv", "summary.json"):
            if (run_dir / name).exists():
                run.log_artifact(run_dir / name)


def experiment_metrics(cfg: dict, summaries: list[dict], planned: int, wall_s: float,
                       gains: dict[str, float]) -> dict:
    exp = cfg["exp"]
    noise = {f"n{s['n_modules']}_{s['posture']}": s["noise_floor_mse"] for s in summaries  # the nominal target's
             if s["noise_floor_mse"] is not None and s["condition"] == NOMINAL}
    compute: dict[str, list[float]] = {}
    for s in summaries:
        if s["compute_ms_mean"] is not None:
            compute.setdefault(str(s["n_modules"]), []).append(s["compute_ms_mean"])
    return {
        "experiment": exp["name"], "title": exp.get("title", exp["name"]), "rig": cfg["rig"]["kind"],
        "steps": cfg["steps"], "frames_per_capture": cfg["frames_per_capture"], "gains": gains,
        "perception": cfg["perception"] or {k: v.get("perception") for k, v in exp["variants"].items()},
        "variants": list(gains), "conditions": list(exp["conditions"]),  # variants: the ones that ran
        "module_counts": sorted({s["n_modules"] for s in summaries}) or exp["module_counts"],
        "postures": list(dict.fromkeys(s["posture"] for s in summaries)) or exp["postures"],
        "mask_drop": exp["mask_drop"], "results": M.aggregate(summaries),
        "noise_floor_mse": noise,
        "runs_planned": planned, "runs_finished": sum(s["status"] == "finished" for s in summaries),
        "failed_runs": [{"run": s["run"], "error": s["error"]} for s in summaries if s["status"] != "finished"],
        "probe_captures": {s["series"]: s["probe_captures"] for s in summaries if s["probe_captures"]},
        "compute_ms_mean_by_n": {n: round(float(np.mean(v)), 1) for n, v in sorted(compute.items())},
        "wall_s": round(wall_s, 1),
    }


SIDE_CAMERA_RIGS = ("sim", "emulated")  # the hardware rig has one webcam so far


def with_side_view(cfg: dict) -> dict:
    """The config with the rig's side camera on (a two-view variant runs): every variant sees the same rig."""
    kind = cfg["rig"]["kind"]
    if kind == "sim":
        return deep_merge(cfg, {"rig": {"camera": {"side_view": True}}})
    if kind == "emulated":
        return deep_merge(cfg, {"rig": {"sim": {"camera": {"side_view": True}}}})
    raise ValueError(f"a two-view controller (ours_2view) needs a second camera; rig={kind} has none yet: run the "
                     "experiment without that variant")


class Progress:
    """Where the experiment is, for the line and the record a stop leaves."""

    def __init__(self, planned: int) -> None:
        self.planned, self.where, self.run, self.index = planned, "starting", None, 0

    def at(self, where: str) -> None:
        self.where, self.run = where, None

    def running(self, spec: RunSpec, index: int) -> None:
        self.where, self.run, self.index = "running", spec, index


def _cause(error: BaseException) -> str:
    """What stopped a run or the experiment, as metrics.json says it."""
    text = f"{type(error).__name__}: {error}" if str(error) else type(error).__name__
    if isinstance(error, SystemExit) and error.code == 128 + signal.SIGTERM:
        text += " (SIGTERM)"
    return text


def _record_stop(error: BaseException, progress: Progress, pool: RigPool, outputs: ExperimentOutputs,
                 metrics_of: Callable[[list[dict]], dict], summaries: list[dict]) -> None:
    """Vent, then put the stop in metrics.json (the run under way among the failed ones) and say it in one line."""
    pool.close()  # vents and closes; a run under way has vented already
    stopped = None
    if progress.run is not None:
        with contextlib.suppress(LoadError):
            stopped = outputs.read_run_summary(progress.run.run_id)
    step = stopped.get("interrupted_at_step") if stopped else None
    metrics = metrics_of(summaries + ([stopped] if stopped else []))
    metrics["interrupted"] = {"error": _cause(error), "during": progress.where,
                              "run": progress.run.run_id if progress.run else None, "step": step}
    saved = f"results so far in {outputs.root}/"
    try:
        outputs.write_metrics(metrics)
    except OSError as e:  # the stop itself may be a full disk; the line still has to come
        saved = f"metrics.json not written ({e})"
    at = f"at step {step} of run {progress.run.run_id} [{progress.index}/{progress.planned}]" \
        if progress.run is not None else f"while {progress.where}"
    if isinstance(error, KeyboardInterrupt | SystemExit):
        log.warning("interrupted %s: rig vented, %s", at, saved)
    else:
        log.error("stopped %s (%s): rig vented, %s", at, first_line(error), saved)


@contextlib.contextmanager
def _recording_stops(progress: Progress, pool: RigPool, outputs: ExperimentOutputs,
                     metrics_of: Callable[[list[dict]], dict], summaries: list[dict]) -> Iterator[None]:
    """Whatever stops the experiment inside: vent, record it (`_record_stop`), let it go on."""
    try:
        yield
    except BaseException as e:
        _record_stop(e, progress, pool, outputs, metrics_of, summaries)
        raise


def run_experiment(cfg: dict, *, rig_factory: Callable[[dict, int], Rig] = make_rig,
                   raise_on_failure: bool = False) -> dict:
    """Run `cfg` (the composed conf/config.yaml as a dict); returns what metrics.json holds."""
    validate(cfg)
    exp, t_start = cfg["exp"], time.perf_counter()
    out = Path(cfg["out_dir"]) if cfg["out_dir"] is not None else Path("reports/experiments") / exp["name"]
    outputs = ExperimentOutputs(out)
    outputs.check_own()  # before any model loads: a refused folder costs nothing
    v_max = float(cfg["rig"]["v_max"])
    drop = MUSCLES.index(exp["mask_drop"]["channel"]) if exp["mask_drop"] else None
    cache: dict = {}
    chosen = cfg.get("variants") or list(exp["variants"])  # `variants=[paper]` runs only those
    try:
        controllers = {name: build_controller(name, variant, models_dir=cfg["models_dir"], v_max=v_max,
                                              perception=cfg["perception"], drop_channel=drop, cache=cache)
                       for name, variant in exp["variants"].items() if name in chosen}
        two_view = [name for name, c in controllers.items() if getattr(c.perception, "uses_side", False)]
        if two_view and cfg["rig"]["kind"] not in SIDE_CAMERA_RIGS and cfg.get("variants") is None:
            log.warning("rig=%s has one camera: leaving out the two-view variants %s (name variants=[...] to "
                        "choose)", cfg["rig"]["kind"], two_view)
            controllers = {name: c for name, c in controllers.items() if name not in two_view}
        elif two_view:
            cfg = with_side_view(cfg)  # every variant sees the side camera (named on one camera: says why not)
        gains = {name: c.gain for name, c in controllers.items()}  # K in effect (a learned variant: its checkpoint's)
        targets = plan_targets(cfg, controllers)
    except (KeyboardInterrupt, SystemExit):
        log.warning("interrupted before the first run: no rig opened, %s untouched", out)
        raise
    conditions = list(exp["conditions"])
    trials = int(exp["trials"])
    planned = len(targets) * len(conditions) * trials * len(controllers)

    def metrics_of(summaries: list[dict]) -> dict:
        return experiment_metrics(cfg, summaries, planned, time.perf_counter() - t_start, gains)

    # only now, with the whole configuration checked, do earlier results make way; metrics.json comes first
    outputs.reset(metrics_of([]))
    outputs.write_config(cfg)
    tracking = bool(cfg["tracking"])
    summaries: list[dict] = []
    log.info("experiment %s: %d runs (%d targets x %d conditions x %d trials x %d variants), %d steps each, "
             "rig=%s -> %s", exp["name"], planned, len(targets), len(conditions), trials, len(controllers),
             cfg["steps"], cfg["rig"]["kind"], out)
    parent_tags = {"exp": exp["name"], "rig": cfg["rig"]["kind"], "level": "experiment"}
    # every capture of the experiment averages frames; data capture builds its rigs from conf/rig alone (1 frame)
    pool = RigPool({**cfg["rig"], "frames_per_capture": cfg["frames_per_capture"]}, exp["conditions"], rig_factory)
    progress = Progress(planned)
    progress.at("opening the MLflow run")
    with contextlib.ExitStack() as stack:
        with _recording_stops(progress, pool, outputs, metrics_of, summaries):  # a stop while MLflow opens
            parent = stack.enter_context(_tracking(tracking, f"experiments/{exp['name']}", exp["name"],
                                                   tags=parent_tags))
        # the stop is recorded (rig vented first) before MLflow closes its run: the later manager exits first
        stack.enter_context(_recording_stops(progress, pool, outputs, metrics_of, summaries))
        parent.log_params({"steps": cfg["steps"], "module_counts": exp["module_counts"], "postures": exp["postures"],
                           "trials": trials, "conditions": exp["conditions"], "variants": exp["variants"],
                           "mask_drop": exp["mask_drop"], "perception": cfg["perception"], "seed": cfg["seed"],
                           "initial_volts": cfg["initial_volts"], "target": cfg["target"],
                           "frames_per_capture": cfg["frames_per_capture"], "gains": gains})
        try:
            for n in sorted({t[0] for t in targets}):
                captured: list[tuple[int, Target]] = []
                seen: dict = {}  # target observations, per perception
                for p_index, (tn, posture, volts, frame) in enumerate(targets):
                    if tn != n:
                        continue
                    progress.at(f"capturing target n{n}_{posture}")
                    if frame is None:
                        target = capture_target(pool.get(n, NOMINAL), posture, volts,
                                                target_seed(cfg["seed"], n, p_index))
                    else:
                        target = Target(posture, n, frame, None, None)
                    outputs.write_target(n, posture, target.frame)
                    captured.append((p_index, target))
                for c_index, condition in enumerate(conditions):
                    progress.at(f"setting up condition {condition} for N = {n}")
                    rig = pool.get(n, condition)
                    for p_index, target in captured:
                        progress.at(f"capturing target n{n}_{target.posture} under {condition}")
                        scored = scored_target(rig, cfg["rig"], exp["conditions"][condition] or {}, target,
                                               scored_seed(cfg["seed"], n, p_index, c_index))
                        for trial in range(trials):
                            for variant, controller in controllers.items():
                                spec = RunSpec(variant, condition, n, target.posture, trial)
                                seed = run_seed(cfg["seed"], n, p_index, trial, c_index)
                                progress.running(spec, len(summaries) + 1)  # a stop records this run as interrupted
                                summary, rows = execute_run(spec, target, controller, rig, cfg, outputs, seed,
                                                            seen, scored)
                                summaries.append(summary)
                                progress.at("recording a run")
                                log.info("[%d/%d] %s: nmse %s -> %s, tip error %s mm (%s, %.1f s)", len(summaries),
                                         planned, spec.run_id, rows[0]["nmse"] if rows else "-",
                                         summary["final_nmse"], summary["final_tip_error_mm"], summary["status"],
                                         summary["wall_s"])
                                metrics = metrics_of(summaries)
                                outputs.write_metrics(metrics)
                                outputs.write_curves(M.mean_curves(summaries))
                                _track_run(parent, tracking, exp["name"], summary, rows, outputs, cfg)
        finally:
            pool.close()
        progress.at("writing the results")
        metrics = metrics_of(summaries)
        outputs.write_metrics(metrics)
        curves = M.mean_curves(summaries)
        outputs.write_curves(curves)
        figure = None
        if curves:
            figure = plots.plot_curves(out / "figures" / "nmse.png",
                                       {f"{s} N={n}": c for (s, n), c in curves.items()},
                                       f"{exp.get('title', exp['name'])} (rig={cfg['rig']['kind']})")
        _track_experiment(parent, metrics, curves, out, figure)
    failed = metrics["failed_runs"]
    log.info("experiment %s: %d/%d runs finished in %.0f s -> %s", exp["name"], metrics["runs_finished"], planned,
             metrics["wall_s"], out / "metrics.json")
    if failed:
        log.error("%d runs failed: %s", len(failed), "; ".join(f"{f['run']}: {f['error']}" for f in failed))
        if raise_on_failure:
            raise ExperimentError(f"{len(failed)} of {planned} runs failed (see {out / 'metrics.json'}); "
                                  f"first: {failed[0]['run']}: {failed[0]['error']}")
    return metrics


def _track_experiment(parent: Run | NoTracking, metrics: dict, curves: dict, out: Path, figure: Path | None) -> None:
    finals = {}
    for series, by_n in metrics["results"].items():
        for n, r in by_n.items():
            for key in ("final_nmse_mean", "final_nmse_std", "final_tip_error_mm_mean", "steps_to_90pct"):
                if r[key] is not None:
                    finals[f"{series}/N{n}/{key}"] = r[key]
    parent.log_metrics(finals, step=metrics["steps"])
    parent.log_history([{"step": t, f"{s}/N{n}/nmse_mean": float(m)} for (s, n), c in curves.items()
                        for t, m in enumerate(c["mean"])])
    parent.set_tags({"runs_finished": metrics["runs_finished"], "runs_failed": len(metrics["failed_runs"])})
    for path in (out / "metrics.json", out / "steps.csv", figure):
        if path is not None and path.exists():
            parent.log_artifact(path)


# --- the command line ----------------------------------------------------------------------------
EXIT_FAILED_RUNS, EXIT_REFUSED, EXIT_SIGINT = 1, 2, 130  # SIGTERM: 143, from SystemExit(128 + 15)


def run_cli(main: Callable[..., object], *args: object, **kwargs: object) -> int:
    """`main(*args, **kwargs)` as a command: its exit status, and one line instead of a traceback for what a lab can
    act on. Runs that failed: 1 (metrics.json lists them). A refused value, folder or file, or a write that failed:
    2, the line naming it. Ctrl-C: 130, SIGTERM: 143, after the runner's line saying where it stopped (both stop
    the run even where the shell that started it ignores SIGINT, as in a background job)."""
    previous = {}
    if threading.current_thread() is threading.main_thread():
        previous = {signal.SIGINT: signal.signal(signal.SIGINT, signal.default_int_handler),
                    signal.SIGTERM: signal.signal(signal.SIGTERM, raise_on_sigterm)}
    try:
        main(*args, **kwargs)
        return 0
    except ExperimentError as e:
        log.error("%s", e)
        return EXIT_FAILED_RUNS
    except KeyboardInterrupt:
        return EXIT_SIGINT
    except (ValueError, OSError) as e:  # the messages name the key, folder or file
        log.debug("refused", exc_info=True)
        log.error("%s", " ".join(line.strip() for line in str(e).splitlines() if line.strip()) or first_line(e))
        return EXIT_REFUSED
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
