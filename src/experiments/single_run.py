"""Running one run: vent, seed, set the target, run the episode, record it; its own failures are recorded."""

from __future__ import annotations

import dataclasses
import logging
import time

from src.control import ModuleCountError, TargetError, VisualController, run_episode
from src.control.loop import vent_quietly
from src.control.perception import MissingViewError
from src.experiments import metrics as M
from src.experiments.conditions import NOMINAL, condition_feedback_affine, scene_only
from src.experiments.outputs import ExperimentOutputs
from src.experiments.plan import RunSpec
from src.experiments.recorder import NonFiniteError, RunRecorder
from src.experiments.stops import cause
from src.experiments.targets import Target, capture_target
from src.rig import Rig
from src.rig.feedback import warp_frame

log = logging.getLogger("experiment")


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
        summary = recorder.summary("interrupted", cause(e), wall_s=time.perf_counter() - t0)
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
