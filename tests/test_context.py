"""The passive-neighbour grid (ours): the plan, the captures, and one pair per image from the driven module."""

import json

import numpy as np
import pytest

from src.data import atomic
from src.data.capture import Sample, _record, grid_plan, pair_module, read_manifest
from src.perception.extractor import PatchConfig
from src.perception.frames import FrameConfig
from src.perception.pipeline import OraclePerception
from src.stages.capture_context import context_plan, run_capture_context
from src.stages.mask_dataset import build
from src.stages.side_channel import add_side_channel

FRAME = {"kind": "canonical", "window_frac": 0.18, "base_y": 0.12, "band_frac": 0.05, "keep_dilate_frac": 0.03}
PATCHES = {"size": 96, "margin": 0.15, "feather": 0.12}


def test_the_plan_drives_one_module_per_sample_with_a_passive_neighbour_below():
    grid = grid_plan(0.5, 5.0, 0)
    plan = context_plan(grid, [1, 2, 3, 4, 5], max_modules=5, seed=0)
    counts = np.bincount([s.driven for s in plan])
    assert len(counts) == 5 and counts.max() - counts.min() <= 1
    for g, s in zip(grid, plan, strict=True):
        assert (s.id, s.seed) == (g.id, g.seed)  # the grid's ids: level, tilted and context share a base
        assert s.n_modules == min(s.driven + 2, 5)
        assert s.volts[s.driven] == g.volts[0]
        assert all(v == (0.0, 0.0, 0.0) for i, v in enumerate(s.volts) if i != s.driven)
    assert context_plan(grid, [1, 2, 3, 4, 5], 5, seed=0) == plan
    with pytest.raises(ValueError, match="positions"):
        context_plan(grid, [0, 6], 5, seed=0)


def test_a_record_without_a_driven_module_is_written_as_before():
    sample = Sample("grid_00001", 1, ((0.0, 0.5, 1.0),), 1)
    assert "driven" not in _record(sample, "h") and pair_module(_record(sample, "h")) == 0
    chain = Sample("grid_00001", 3, ((0.0,) * 3, (0.0, 0.5, 1.0), (0.0,) * 3), 1, driven=1)
    assert _record(chain, "h")["driven"] == 1 and pair_module(_record(chain, "h")) == 1


def test_each_context_image_gives_the_driven_modules_pair_in_both_views(tmp_path):
    capture = {"rig": "sim", "grid_step_v": 5.0, "seed": 0}  # 8 grid voltages
    context = {"positions": [2, 3], "max_modules": 5, "pitch_deg": [0, 20], "side_view": True, "seed": 0}
    summary = run_capture_context(capture, context, tmp_path)
    assert summary["positions"] == {"2": 4, "3": 4}
    assert json.loads((tmp_path / "summary.json").read_text()) == summary
    # resumes: a second run captures nothing
    again = run_capture_context(capture, context, tmp_path)
    assert set(again["sets"]) == set(summary["sets"]) != set() and set(again["side_sets"]) == set(summary["sets"])
    assert all(s["captured"] == 0 for s in [*again["sets"].values(), *again["side_sets"].values()])
    maskset, report = build([tmp_path / "grid"], tmp_path, "oracle", PATCHES, FRAME)
    assert report["samples"] == 8 and report["unformed"] == 0
    records = {prefix_id: rec for prefix_id, rec in
               ((f"{d.name}/{r['id']}", r) for d in (tmp_path / "grid").iterdir() for r in read_manifest(d))}
    frame = FrameConfig.from_dict({**FRAME, "image_height": 640})
    for sid, volts, masks in zip(maskset.ids, maskset.volts, maskset.masks, strict=True):
        rec = records[sid]
        assert rec["n_modules"] in (3, 4) and np.allclose(volts, rec["volts"][rec["driven"]])
        d = tmp_path / "grid" / sid.split("/")[0]
        obs = OraclePerception(PatchConfig.from_dict(PATCHES)).observe(
            atomic.read_png(d / rec["file"]), atomic.read_png(d / "labels" / rec["file"], rgb=False), frame)
        assert np.array_equal(masks, obs.masks[rec["driven"]])
    assert sorted(maskset.base.tolist()) == list(range(8))
    two_view, side_report = add_side_channel(maskset, [tmp_path / "side"], "oracle", tmp_path)
    assert side_report["unformed"] == 0 and two_view.masks.shape[1] == 4
    assert two_view.masks[:, 3].any(axis=(1, 2)).all()


def test_the_side_view_is_refused_before_capturing_on_a_rig_without_one(tmp_path):
    capture = {"rig": "hardware", "grid_step_v": 5.0, "seed": 0}
    context = {"positions": [2], "max_modules": 5, "pitch_deg": [0], "side_view": True, "seed": 0}
    with pytest.raises(ValueError, match="side_view: false"):
        run_capture_context(capture, context, tmp_path)
    assert not any(tmp_path.iterdir())
