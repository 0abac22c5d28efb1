"""Full control-step compute latency by module count (target ≤ 500 ms for N = 5 on 2 CPU cores).

One step of the paper's controller on a sim image: perception (module segmenter, extractor, actuator
segmenter on every patch in one batch) + reconstruction + one batched voltage-predictor pass + the
update. `latency_ms` is the worst case: one channel of every module missing, so the reconstructor runs
for all N; `latency_ms_no_missing_channel` skips it. `latency_ms_ours` is the same worst case for
`ours` (canonical frames: plate fits and rotated patches), when its checkpoint is there, and
`latency_ms_ours_backtrack` for `ours_backtrack` (the same step judged by its outline). Median over
repeated steps after a warm-up. The trained segmenters are required; a controller or reconstructor
checkpoint that is not there yet is replaced by the same architecture with random weights (same
compute), and the report says so.
"""

from __future__ import annotations

import os
import statistics

import numpy as np
import torch

from src.bench import write_report
from src.config import ROOT, load_params, load_perception_chain, load_rig_config
from src.control.backtrack import StepBacktrack
from src.control.controller import WholeBodyController
from src.control.perception import FramePerception
from src.control.variants import learned_perception_choices
from src.experiments.config import compose_config
from src.experiments.targets import posture_volts
from src.learning.models import MaskFiller, Reconstructor, VoltageEstimator, build_predictor
from src.perception.frames import FrameConfig
from src.rig.sim import SimRig

MODELS = ROOT / "models"


def _predictor(patch: dict, name: str = "controller_paper") -> tuple[VoltageEstimator, str]:
    path = MODELS / f"{name}.pt"
    if path.is_file():
        return VoltageEstimator.load(path), str(path.relative_to(ROOT))
    arch = load_params("controller_paper", ROOT / "params.yaml")["arch"]  # the network the pipeline trains
    meta = {"kind": "controller", "arch": arch, "patch": patch, "v_max": 5.0, "gain": 0.5, "predicts": "absolute"}
    return VoltageEstimator(build_predictor(meta), meta), "random weights (models/controller_paper.pt not there yet)"


def _filler() -> tuple[MaskFiller, str]:
    path = MODELS / "reconstructor.pt"
    if path.is_file():
        return MaskFiller.load(path), str(path.relative_to(ROOT))
    base = int(load_params("reconstructor", ROOT / "params.yaml")["arch"]["base"])
    return MaskFiller(Reconstructor(base), {"v_max": 5.0}), "random weights (models/reconstructor.pt not there yet)"


def _pair(perception: FramePerception, cfg: dict, postures: dict, n: int) -> tuple | None:
    """(target, current) sim frames, both with n modules detected: the first such pair of postures."""
    with SimRig(cfg, n) as rig:
        frames = [("rest", rig.step(np.zeros((n, 3))))]
        frames += [(name, rig.step(posture_volts(postures, name, n, rig.v_max))) for name in postures]
    counted = [(name, f) for name, f in frames if perception.observe(f).n_modules == n]
    targets = [x for x in counted if x[0] != "rest"]
    currents = [x for x in counted if x[0] == "rest"] + targets
    for target in targets:
        for current in currents:
            if current[0] != target[0]:
                return target, current
    return None


def _timed_steps(ctl: WholeBodyController, target, current, n: int, repeats: int) -> list:
    """`repeats` steps toward `target` from `current` after a warm-up; skipped steps (a noisy miscount times
    perception only) are dropped unless every step was skipped."""
    ctl.set_target(target, n)
    volts = np.zeros((n, 3))
    for _ in range(2):  # warm-up
        ctl.step(current, volts)
    runs = [ctl.step(current, volts) for _ in range(repeats)]
    return [r for r in runs if not r.skipped] or runs


def main(repeats: int = 5) -> None:
    torch.set_flush_denormal(True)
    torch.set_num_threads(min(2, os.cpu_count() or 1))  # the target machine: 2 cores
    choices = learned_perception_choices(load_perception_chain())  # the experiments' run-time choices
    perception = FramePerception("learned", module_ckpt=MODELS / "module_segmenter.pt",
                                 actuator_ckpt=MODELS / "actuator_segmenter.pt", **choices)
    predictor, predictor_src = _predictor(perception.patch.as_dict())
    filler, filler_src = _filler()
    worst = WholeBodyController(perception, predictor, filler=filler, drop_channel=0, name="bench")
    plain = WholeBodyController(perception, predictor, filler=filler, name="bench")
    cfg, postures = load_rig_config("sim"), compose_config()["postures"]
    latency, plain_latency, parts, images = {}, {}, {}, {}
    for n in range(1, 6):
        pair = _pair(perception, cfg, postures, n)
        if pair is None:  # a step on a miscounted image is skipped and would time perception alone
            latency[str(n)] = plain_latency[str(n)] = None
            images[str(n)] = "no posture pair the module segmenter counts right"
            continue
        (target_name, target), (current_name, current) = pair
        images[str(n)] = f"target {target_name}, current {current_name}"
        runs = {key: _timed_steps(ctl, target, current, n, repeats) for key, ctl in (("worst", worst),
                                                                                    ("plain", plain))}
        latency[str(n)] = round(statistics.median(r.timing_ms["compute_ms"] for r in runs["worst"]), 1)
        plain_latency[str(n)] = round(statistics.median(r.timing_ms["compute_ms"] for r in runs["plain"]), 1)
        parts[str(n)] = {k: round(statistics.median(r.timing_ms.get(k, 0.0) for r in runs["worst"]), 1)
                         for k in ("perception_ms", "reconstruct_ms", "predict_ms")}
    latency_ours, ours_src = _ours_latency(choices, cfg, postures, repeats)
    write_report("control_step", {
        "latency_ms": latency, "target_ms_n5": 500, "latency_ms_no_missing_channel": plain_latency,
        "latency_ms_ours": latency_ours and latency_ours["ours"], "controller_ours": ours_src,
        "latency_ms_ours_backtrack": latency_ours and latency_ours["ours_backtrack"],
        "parts_ms": parts, "images": images, "threads": torch.get_num_threads(),
        "device": str(perception.learned.device),
        "controller": predictor_src, "reconstructor": filler_src, "repeats": repeats,
        "load_average_1min": round(os.getloadavg()[0], 2),
    })


def _ours_latency(choices: dict, cfg: dict, postures: dict, repeats: int) -> tuple[dict | None, str]:
    """Worst-case step latency by N of `ours` and of `ours_backtrack` (None without their checkpoints)."""
    path, filler_path = MODELS / "controller_ours.pt", MODELS / "reconstructor_ours.pt"
    if not (path.is_file() and filler_path.is_file()):
        return None, "models/controller_ours.pt or reconstructor_ours.pt not there yet"
    predictor, filler = VoltageEstimator.load(path), MaskFiller.load(filler_path)
    perception = FramePerception("learned", module_ckpt=MODELS / "module_segmenter.pt",
                                 actuator_ckpt=MODELS / "actuator_segmenter.pt",
                                 frame=FrameConfig.from_dict(predictor.meta["frame"]), **choices)
    judging = compose_config(["exp=structural"])["exp"]["variants"]["ours_backtrack"]["backtrack"]
    controllers = {"ours": WholeBodyController(perception, predictor, filler=filler, drop_channel=0, name="bench-ours"),
                   "ours_backtrack": WholeBodyController(perception, predictor, filler=filler, drop_channel=0,
                                                         backtrack=StepBacktrack(cfg["v_max"], **judging),
                                                         name="bench-ours_backtrack")}
    out = {key: {} for key in controllers}
    for n in range(1, 6):
        pair = _pair(perception, cfg, postures, n)
        for key, ctl in controllers.items():
            runs = None if pair is None else _timed_steps(ctl, pair[0][1], pair[1][1], n, repeats)
            out[key][str(n)] = None if runs is None else \
                round(statistics.median(r.timing_ms["compute_ms"] for r in runs), 1)
    return out, str(path.relative_to(ROOT))


if __name__ == "__main__":
    main()
