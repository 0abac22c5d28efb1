"""Capture: the planned sets, atomic writes, and a resume after a hard kill that ends identical."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from src.config import ROOT, load_params, load_rig_config, with_profile
from src.core import labels as L
from src.data.atomic import read_png
from src.data.capture import (
    MANIFEST,
    OneRobotAtATime,
    capture_set,
    grid_plan,
    pose_plan,
    read_manifest,
    training_pose_plan,
)
from src.stages.capture import run_capture


def test_default_plans_have_the_paper_sizes():
    p = load_params("capture", ROOT / "params.yaml")
    grid = grid_plan(p["grid_step_v"], 5.0, p["seed"])
    assert len(grid) == 1331 and len({s.volts for s in grid}) == 1331
    assert {v for s in grid for v in s.volts[0]} == {i * 0.5 for i in range(11)}
    poses = pose_plan(p["poses_per_n"], p["module_counts"], 5.0, p["seed"])
    assert len(poses) == 250
    training = training_pose_plan(p, 5.0)
    assert len(training) == 400 and training[:250] == poses  # and 30 bent chains per N
    assert len({s.id for s in training}) == 400 and len({s.seed for s in training + grid}) == 400 + len(grid)
    assert all(len(s.volts) == s.n_modules for s in poses)
    assert all(0 <= v <= 5 for s in poses for t in s.volts for v in t)
    assert len({s.seed for s in grid + poses}) == len(grid) + len(poses)
    assert pose_plan(3, [2], 5.0, 0) == pose_plan(3, [2], 5.0, 0)
    coherent = pose_plan(5, [4], 5.0, 0, coherence=(1.0, 1.0))
    assert all(len(set(s.volts)) == 1 for s in coherent)  # the whole robot bends one way
    independent = pose_plan(5, [4], 5.0, 0, coherence=(0.0, 0.0))
    assert all(len(set(s.volts)) == 4 for s in independent)


def _smoke_params(tmp_path: Path) -> Path:
    params = with_profile(yaml.safe_load((ROOT / "params.yaml").read_text()),
                          yaml.safe_load((ROOT / "params.smoke.yaml").read_text()), "smoke")
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(params))
    return path


def _lines(path: Path) -> int:
    return len(path.read_text().splitlines()) if path.exists() else 0


def test_capture_resumes_after_kill_and_matches_an_uninterrupted_run(tmp_path):
    params_file = _smoke_params(tmp_path)
    params = load_params("capture", params_file)
    killed, reference = tmp_path / "killed", tmp_path / "reference"

    proc = subprocess.Popen(
        [sys.executable, "-m", "src.stages.capture", "--out", str(killed), "--params", str(params_file)],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    deadline = time.time() + 120
    while _lines(killed / "grid" / MANIFEST) < 6 and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    partial = _lines(killed / "grid" / MANIFEST)
    assert 6 <= partial < 27, "the kill should land mid-grid"

    resumed = run_capture(params, killed)
    assert resumed["grid"]["reused"] >= partial - 1 and resumed["grid"]["captured"] >= 1
    run_capture(params, reference)

    for subset, n in (("grid", 27), ("poses", 15)):  # poses: 2 random and 1 bent per N
        records = read_manifest(killed / subset)
        assert [r["id"] for r in records] == [r["id"] for r in read_manifest(reference / subset)]
        assert len(records) == n and len({r["id"] for r in records}) == n
        files = sorted(p.relative_to(killed / subset) for p in (killed / subset).rglob("*") if p.is_file())
        ref_files = sorted(p.relative_to(reference / subset) for p in (reference / subset).rglob("*") if p.is_file())
        assert files == ref_files  # no temporaries, no duplicates
        for rel in files:
            if rel.name != MANIFEST:
                assert (killed / subset / rel).read_bytes() == (reference / subset / rel).read_bytes(), rel
    img = read_png(killed / "poses" / "pose_n2_000.png")
    assert img.shape == (640, 480, 3)
    labels = read_png(killed / "poses" / "labels" / "pose_n2_000.png", rgb=False)
    assert L.modules_present(labels) == [0, 1]


def test_rerun_skips_done_samples_ignores_torn_lines_and_drops_stale_ones(tmp_path):
    params = load_params("capture", _smoke_params(tmp_path))
    out = tmp_path / "cap"
    run_capture(params, out)
    manifest = out / "poses" / MANIFEST
    with manifest.open("a") as f:
        f.write('{"id": "pose_n1_0')  # a line torn by a kill
    (out / "poses" / ".pose_n1_000.png.123.tmp").write_bytes(b"partial")
    again = run_capture(params, out)
    assert again["grid"]["captured"] == 0 and again["poses"]["captured"] == 0
    assert not list((out / "poses").glob(".*.tmp"))
    assert all(json.loads(line) for line in manifest.read_text().splitlines())

    fewer = {**params, "poses_per_n": 1}
    summary = run_capture(fewer, out)
    assert summary["poses"] == {"planned": 10, "captured": 0, "reused": 10}
    assert sorted(p.stem for p in (out / "poses").glob("*.png")) == sorted(
        [f"pose_n{n}_000" for n in range(1, 6)] + [f"bent_n{n}_000" for n in range(1, 6)])


def test_labelme_annotations_of_pose_images(tmp_path):
    params = load_params("capture", _smoke_params(tmp_path))
    out = tmp_path / "cap"
    run_capture({**params, "grid_step_v": 5.0, "poses_per_n": 1, "module_counts": [3]}, out)
    doc = json.loads((out / "poses" / "pose_n3_000.json").read_text())
    assert doc["imagePath"] == "pose_n3_000.png" and (doc["imageWidth"], doc["imageHeight"]) == (480, 640)
    modules = [s for s in doc["shapes"] if s["label"] == "module"]
    assert [s["group_id"] for s in modules] == [1, 2, 3]
    centers_y = [np.mean(np.array(s["points"])[:, 1]) for s in modules]
    assert centers_y == sorted(centers_y)  # module 1 at the top
    muscles = {(s["label"], s["group_id"]) for s in doc["shapes"] if s["label"] != "module"}
    assert muscles == {(m, g) for m in ("left", "center", "right") for g in (1, 2, 3)}


@pytest.mark.parametrize("bad_rig", ["nonexistent"])
def test_unknown_rig_config_is_a_clear_error(tmp_path, bad_rig):
    params = load_params("capture", _smoke_params(tmp_path))
    from hydra.errors import MissingConfigException

    with pytest.raises(MissingConfigException, match=f"Could not find 'rig/{bad_rig}'") as info:
        run_capture({**params, "rig": bad_rig}, tmp_path / "x")
    assert "\tsim\n" in str(info.value) and "\thardware\n" in str(info.value)  # the choices are listed


def test_hard_chains_bend_the_whole_robot_hard_mostly_in_depth():
    from src.data.capture import HARD_BENDS, hard_pose_plan

    plan = hard_pose_plan(40, [3, 5], 5.0, seed=3)
    assert len(plan) == 80 and len({s.id for s in plan}) == 80 and len({s.seed for s in plan}) == 80
    assert [s.volts for s in plan] == [s.volts for s in hard_pose_plan(40, [3, 5], 5.0, seed=3)]
    v = np.array([s.volts for s in plan if s.n_modules == 5])
    assert v.min() >= 0 and v.max() <= 5
    driven = v.mean(1) >= 0.7 * 0.8 * 5  # each pose's common bend: its driven muscles high on every module
    assert driven.any(1).all()
    depth = sum(tuple(np.flatnonzero(d)) in HARD_BENDS[:2] for d in driven)
    assert depth >= 0.4 * len(driven)  # toward and away from the camera, where tip modules foreshorten


def test_capture_in_worker_processes_writes_what_one_process_writes(tmp_path):
    rig_cfg = load_rig_config("sim", [])
    plan = pose_plan(2, [1, 2], 5.0, 4)
    for workers in (1, 2):
        with OneRobotAtATime(rig_cfg, prompt=None) as rig_for:
            counts = capture_set(plan, tmp_path / str(workers), rig_for, "h", annotate=True, workers=workers)
        assert counts == {"planned": 4, "captured": 4, "reused": 0}
    one, two = tmp_path / "1", tmp_path / "2"
    files = sorted(p.relative_to(one) for p in one.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(two) for p in two.rglob("*") if p.is_file()) and len(files) == 13
    for rel in files:  # the manifest too: its lines in plan order
        assert (one / rel).read_bytes() == (two / rel).read_bytes(), rel
