"""Shared by the control, experiment and MLflow tests: tiny checkpoints of the real classes, configs.

No test lives here; the fixtures are imported by tests/test_control*.py, test_experiments*.py and
test_mlflow*.py. CI has no models/, so everything a test needs is built here, in a tmp folder.
"""

from __future__ import annotations

import csv
import os
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from src.config import ROOT, load_params, load_perception_chain, with_profile
from src.core import labels as L
from src.core.labels import MUSCLES
from src.experiments.config import compose_config, experiment_names
from src.experiments.runner import run_experiment
from src.learning.models import Reconstructor, build_predictor, save_checkpoint
from src.rig.sim import SimRig

EXPERIMENTS = experiment_names()

PATCH = dict(load_perception_chain()["patches"])
ARCH = {"channels": [8, 16, 16], "kernel": 5, "hidden": 16, "dropout": 0.0}  # the real network, small for speed


def controller_meta(variant: str = "paper", gain: float = 0.5) -> dict:
    meta = {"kind": "controller", "variant": variant, "arch": ARCH, "patch": PATCH, "v_max": 5.0, "gain": gain,
            "predicts": "absolute", "channel_order": list(MUSCLES)}
    if variant.startswith("ours"):  # canonical module frames and delta prediction, as params.yaml trains it
        frame = dict(load_params("mask_dataset_ours", ROOT / "params.yaml")["frame"])
        meta |= {"predicts": "delta", "gain": 1.0, "frame": frame}
    if variant == "ours_2view":  # plus the side view's silhouette channel
        meta |= {"mask_channels": 4, "views": ["front", "side"], "side_frame": frame}
    return meta


def write_constant_controller(path: Path, v_hat: list[float] | float, variant: str = "paper",
                              gain: float = 0.5) -> Path:
    """A real VoltagePredictor whose output is fixed: last layer weights 0, bias v_hat / V_max."""
    torch.manual_seed(0)
    meta = controller_meta(variant, gain)
    model = build_predictor(meta)
    with torch.no_grad():
        model.head[-1].weight.zero_()
        model.head[-1].bias.copy_(torch.as_tensor(v_hat, dtype=torch.float32).expand(3) / 5.0)
    save_checkpoint(path, model, meta)
    return path


def write_random_controller(path: Path, variant: str = "paper", seed: int = 0) -> Path:
    torch.manual_seed(seed)
    meta = controller_meta(variant)
    model = build_predictor(meta)
    save_checkpoint(path, model, meta)
    return path


def write_reconstructor(path: Path, seed: int = 0, frame: dict | None = None) -> Path:
    torch.manual_seed(seed)
    meta = {"kind": "reconstructor", "arch": {"base": 4}, "patch": PATCH, "v_max": 5.0,
            "channel_order": list(MUSCLES)}
    if frame is not None:  # trained on canonical-frame masks
        meta["frame"] = frame
    save_checkpoint(path, Reconstructor(4), meta)
    return path


def write_untrained_segmenters(models: Path) -> None:
    """The real segmenter architecture, untrained (it detects nothing): for the learned-perception path."""
    from src.perception.segmenter import build_segmenter, save_segmenter

    params = ROOT / "params.yaml"
    module_cfg = {k: v for k, v in load_params("module_segmenter", params).items() if k != "profile"}
    actuator_cfg = {k: v for k, v in load_params("actuator_segmenter", params).items() if k != "profile"}
    actuator_cfg["patch"] = PATCH
    for cfg in (module_cfg, actuator_cfg):  # training measures these on its data set; any values do here
        cfg["image_mean"], cfg["image_std"] = [0.5, 0.5, 0.5], [0.25, 0.25, 0.25]
        cfg["inference_precision"] = "fp32"  # random weights score near the thresholds: keep the proposals expected
    torch.manual_seed(0)
    save_segmenter(models / "module_segmenter.pt", build_segmenter(module_cfg, initialize=False), module_cfg)
    save_segmenter(models / "module_segmenter_side.pt", build_segmenter(module_cfg, initialize=False), module_cfg)
    save_segmenter(models / "actuator_segmenter.pt", build_segmenter(actuator_cfg, initialize=False), actuator_cfg)


@pytest.fixture(scope="session")
def tiny_models(tmp_path_factory) -> Path:
    """models_dir with both controllers (paper: moves toward 2.5 V; noaug: random), a reconstructor and
    untrained segmenters."""
    models = tmp_path_factory.mktemp("models")
    write_random_controller(models / "controller_paper.pt", "paper", seed=1)
    write_random_controller(models / "controller_paper_noaug.pt", "paper_noaug", seed=2)
    write_random_controller(models / "controller_ours.pt", "ours", seed=3)
    write_random_controller(models / "controller_ours_2view.pt", "ours_2view", seed=4)
    write_reconstructor(models / "reconstructor.pt")
    write_reconstructor(models / "reconstructor_ours.pt", frame=controller_meta("ours")["frame"])
    write_untrained_segmenters(models)
    return models


def tiny_overrides(exp: str, models: Path, out: Path, *extra: str) -> list[str]:
    """A tiny, fast experiment: oracle perception, one N, one posture (no random targets), 2 steps, no MLflow."""
    return [f"exp={exp}", f"models_dir={models}", f"out_dir={out}", "perception=oracle", "steps=2", "tracking=false",
            "exp.module_counts=[1]", "exp.postures=[rightward]", "exp.trials=1",
            "exp.random_targets.per_n=0", *extra]


def experiment_config(exp: str, models: Path, out: Path, *extra: str) -> dict:
    return compose_config(tiny_overrides(exp, models, out, *extra))


def run_extra_variant(variant: str, models: Path, out: Path, steps: int = 5) -> list[dict]:
    """A conf/controller variant (listed in the structural experiment or not) run alone on the structural N = 2
    target, checked to finish with every command within [0, V_max]: its steps.csv rows."""
    listed = variant in compose_config(["exp=structural"])["exp"]["variants"]
    extra = [] if listed else [f"+controller@exp.variants.{variant}={variant}"]
    cfg = experiment_config("structural", models, out, *extra, f"only_variants=[{variant}]", "exp.module_counts=[2]",
                            f"steps={steps}")
    metrics = run_experiment(cfg, raise_on_failure=True)
    assert metrics["runs_finished"] == 1 and metrics["variants"] == [variant]
    rows = list(csv.DictReader((out / "steps.csv").open()))
    assert len(rows) == steps + 1  # the start, then each step
    volts = [np.array(r["volts"].split(";"), float) for r in rows]
    assert all(((v >= 0) & (v <= float(cfg["rig"]["v_max"]))).all() for v in volts)
    return rows


def smoke_params(path: Path, models: Path, **evaluate) -> Path:
    """A params file with the evaluate section proposed for params.yaml (smoke profile active)."""
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    params["evaluate"] = {"rig": "sim", "perception": None, "overrides": [], **evaluate}
    smoke = yaml.safe_load((ROOT / "params.smoke.yaml").read_text())["evaluate"]  # the smoke profile's sizes
    params = with_profile(params, {"evaluate": {**smoke, "overrides": [*smoke["overrides"], f"models_dir={models}"]}},
                          "smoke")
    path.write_text(yaml.safe_dump(params, sort_keys=False))
    return path


class RecordingSim(SimRig):
    """The sim, recording every command that reaches the actuators; optionally hiding the lowest module
    from the labels (so the oracle sees one module fewer) on chosen captures."""

    def __init__(self, cfg: dict, n: int, hide_at: set[int] = frozenset(), hide_from: int | None = None) -> None:
        super().__init__(cfg, n)
        self.sent: list[np.ndarray] = []
        self.captures, self.hide_at, self.hide_from = 0, set(hide_at), hide_from

    def _send(self, volts: np.ndarray) -> None:
        self.sent.append(volts.copy())
        super()._send(volts)

    def capture(self):
        frame = super().capture()
        i, self.captures = self.captures, self.captures + 1
        if i in self.hide_at or (self.hide_from is not None and i >= self.hide_from):
            frame.labels[L.module_mask(frame.labels, self.n_modules - 1)] = 0
        return frame


@pytest.fixture(scope="session")
def smoke_suite(tiny_models, tmp_path_factory) -> dict:
    """Every conf/exp/* through the evaluate stage on the smoke profile, tracked in a fresh MLflow store."""
    from src.stages import evaluate

    root = tmp_path_factory.mktemp("suite")
    params = smoke_params(root / "params.yaml", tiny_models)
    db = root / "mlflow.db"
    old_uri, old_cwd = os.environ.get("MLFLOW_TRACKING_URI"), os.getcwd()
    os.environ["MLFLOW_TRACKING_URI"] = f"sqlite:///{db}"
    os.chdir(root)  # MLflow puts a new store's artifacts under ./mlruns
    try:
        for exp in EXPERIMENTS:
            evaluate.main(["--exp", exp, "--params", str(params), "--out", str(root / "experiments" / exp)])
    finally:
        os.chdir(old_cwd)
        if old_uri is None:
            os.environ.pop("MLFLOW_TRACKING_URI", None)
        else:
            os.environ["MLFLOW_TRACKING_URI"] = old_uri
    return {"root": root, "experiments": root / "experiments", "db": db, "params": params}
