"""End to end: `dvc repro` of the real dvc.yaml on the smoke profile, in a scratch workspace."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from pycocotools.coco import COCO

from src import smoke, workspace
from src.config import ROOT, deep_merge, load_params, load_perception_chain, with_profile
from src.experiments.config import experiment_names


@pytest.mark.slow
def test_smoke_pipeline_runs_through_dvc(tmp_path):
    ws = smoke.run(tmp_path / "ws")
    summary = json.loads((ws / "data/capture/summary.json").read_text())
    assert summary["grid"]["planned"] == 27 and summary["poses"]["planned"] == 15  # 2 random, 1 bent per N
    assert len(list((ws / "data/capture/grid").glob("grid_*.png"))) == 27
    tilted = json.loads((ws / "data/capture_tilted/summary.json").read_text())  # the grid once more, tilted bases
    assert sum(s["planned"] for s in tilted["sets"].values()) == 27 and len(tilted["sets"]) == 6
    context = json.loads((ws / "data/capture_context/summary.json").read_text())  # and among passive neighbours
    assert sum(s["planned"] for s in context["sets"].values()) == 27 and sum(context["positions"].values()) == 27
    coco = COCO(str(ws / "data/coco/modules/train.json"))
    val = COCO(str(ws / "data/coco/modules/val.json"))
    assert len(coco.imgs) + len(val.imgs) == 15
    assert len(coco.anns) + len(val.anns) == 3 * (1 + 2 + 3 + 4 + 5)  # one instance per module
    lock = yaml.safe_load((ws / "dvc.lock").read_text())
    assert set(lock["stages"]) >= {"capture", "coco@modules", "module_segmenter", "actuator_segmenter",
                                   "evaluate_perception"}
    seconds = json.loads((ws / "stage_seconds.json").read_text())  # what the rebuild benchmark reports
    assert set(seconds) == set(lock["stages"]) and all(s >= 0 for s in seconds.values())
    # perception: both checkpoints load safely and carry their preprocessing; metrics have every key
    from src.perception.segmenter import load_segmenter

    _, module_cfg = load_segmenter(ws / "models/module_segmenter.pt")
    _, actuator_cfg = load_segmenter(ws / "models/actuator_segmenter.pt")
    assert module_cfg["classes"] == ["module"] and actuator_cfg["classes"] == ["left", "center", "right"]
    assert actuator_cfg["patch"] == load_perception_chain()["patches"]
    metrics = json.loads((ws / "reports/segmenters/metrics.json").read_text())
    assert {"segm_AP", "segm_AP50", "bbox_AP50"} <= set(metrics["module"]) <= set(metrics["actuator"]) | {"images"}
    assert set(metrics["actuator_mask_iou"]) == {"left", "center", "right"}
    assert set(metrics["module_count_accuracy_by_n"]) == {"1", "2", "3", "4", "5"}
    # learning and experiments: every metrics file the issues ask for, and the summary against the paper
    learning = json.loads((ws / "reports/learning/metrics.json").read_text())
    assert {"controller_val_mae_volts", "controller_noaug_val_mae_volts_augmented_pairs"} <= set(learning)
    assert set(learning["reconstructor_val_iou"]) == {"left", "center", "right"}
    for exp in experiment_names():
        results = json.loads((ws / f"reports/experiments/{exp}/metrics.json").read_text())["results"]
        assert results, exp
        for by_n in results.values():
            assert {"final_nmse_mean", "final_nmse_std", "final_tip_error_mm_mean", "steps_to_90pct"} <= set(by_n["2"])
    assert "| 5-module final error |" in (ws / "reports/summary.md").read_text()
    patches = json.loads((ws / "data/actuator_patches/summary.json").read_text())
    assert patches["written"] == 8 and len(list((ws / "data/coco/actuators").glob("*.json"))) == 2
    # a second repro finds everything up to date and does not capture again
    smoke.run(ws)
    assert json.loads((ws / "data/capture/summary.json").read_text()) == summary
    # shared through a DVC remote: a copy holding what git holds is up to date after `dvc pull`
    from dvc.repo import Repo

    def dvc(*args: str, cwd: Path) -> str:
        return subprocess.run([sys.executable, "-m", "dvc", *args], cwd=cwd, check=True, capture_output=True,
                              text=True).stdout

    dvc("remote", "add", "-d", "lab", str(tmp_path / "remote"), cwd=ws)
    dvc("push", "-q", cwd=ws)
    with Repo(str(ws)) as repo:
        cached = {Path(out.fs_path) for out in repo.index.outs if out.use_cache} | {ws / ".dvc/cache", ws / ".dvc/tmp"}
    copy = tmp_path / "copy"
    shutil.copytree(ws, copy, ignore=lambda d, names: {n for n in names if Path(d) / n in cached})
    assert "not in cache" in dvc("status", cwd=copy)
    dvc("pull", "-q", cwd=copy)
    assert "Data and pipelines are up to date" in dvc("status", cwd=copy)
    # the training-seed study: the chain ours runs on retrained with seed 1, the rest restored from this build's cache
    from src.bench import seeds

    report = tmp_path / "seeds.json"
    seeds.main(["--from", str(ws), "--dir", str(tmp_path / "seeds"), "--seeds", "1", "--report", str(report)])
    study = json.loads(report.read_text())
    seed_1 = study["by_seed"]["1"]
    assert {"module_segmenter", "actuator_segmenter", "train@controller_ours"} <= set(seed_1["stages_s"])
    assert "capture" not in seed_1["stages_s"]  # not captured again: the data is the build's
    assert set(study["spread"]) == set(study["by_seed"]["0"]["structural"]) == {"2"}
    assert all(s["seeds"] == 2 and s["std"] is not None for s in study["spread"].values())
    retrained = Path(seed_1["workspace"]) / "models/controller_ours.pt"
    assert retrained.read_bytes() != (ws / "models/controller_ours.pt").read_bytes()


def test_a_default_workspace_runs_the_project_params_as_they_are(tmp_path):
    ws = workspace.prepare(tmp_path / "ws", "default")
    assert yaml.safe_load((ws / "params.yaml").read_text()) == yaml.safe_load((ROOT / "params.yaml").read_text())
    assert (ws / "src/stages/capture.py").is_file() and (ws / "conf/perception_chain.yaml").is_file()
    smoke_ws = workspace.prepare(tmp_path / "smoke", "smoke")
    assert load_params("capture", smoke_ws / "params.yaml")["profile"] == "smoke"


def test_smoke_overrides_only_keys_that_exist():
    """The smoke profile changes sizes, never introduces keys: a typo there would silently do nothing."""
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    smoke_params = with_profile(params, yaml.safe_load((ROOT / "params.smoke.yaml").read_text()), "smoke")
    assert smoke_params["profile"] == "smoke" and smoke_params["capture"]["grid_step_v"] == 2.5
    assert smoke_params["capture"]["seed"] == params["capture"]["seed"]  # what the profile leaves, stays
    with pytest.raises(KeyError, match=r"params.smoke.yaml: capture.grid_stepv is not a key of params.yaml"):
        with_profile(params, {"capture": {"grid_stepv": 1.0}}, "smoke")
    with pytest.raises(KeyError, match=r"controller_papr is not a key"):
        with_profile(params, {"controller_papr": {"iterations": 1}}, "smoke")
    assert load_params("capture", ROOT / "params.yaml")["profile"] == "default"
    assert deep_merge({"a": {"b": 1, "c": 2}}, {"a": {"b": 3}}) == {"a": {"b": 3, "c": 2}}
