"""The tilted-base grid (ours): pitch assignment, the sim's tilted base, one mask set from several grids."""

import copy

import numpy as np
import pytest

from src.data.capture import ViewOf, capture_set, grid_plan
from src.rig.sim import SimRig
from src.rig.sim_model import build_mjcf
from src.stages import mask_dataset, side_channel
from src.stages.capture_tilted import assign_pitches, pitch_dir
from src.stages.mask_dataset import build
from src.stages.side_channel import add_side_channel


def tilted(cfg: dict, pitch: float) -> dict:
    cfg = copy.deepcopy(cfg)
    cfg["robot"]["base_pitch_deg"] = pitch
    return cfg


def test_every_pitch_is_drawn_equally_often_and_reproducibly():
    a = assign_pitches(1331, [-30, -20, -10, 10, 20, 30], seed=0)
    counts = np.unique(a, return_counts=True)[1]
    assert counts.max() - counts.min() <= 1 and len(counts) == 6
    assert np.array_equal(a, assign_pitches(1331, [-30, -20, -10, 10, 20, 30], seed=0))
    assert not np.array_equal(a, assign_pitches(1331, [-30, -20, -10, 10, 20, 30], seed=1))
    with pytest.raises(ValueError, match="pitch_deg"):
        assign_pitches(10, [], seed=0)


def test_a_level_base_leaves_the_model_untouched_and_a_pitch_swings_the_end_in_depth(clean_cfg):
    assert build_mjcf(tilted(clean_cfg, 0.0), 2) == build_mjcf(clean_cfg, 2)
    volts = np.array([[1.0, 2.0, 3.0]])
    ends = {}
    for pitch in (-20.0, 0.0, 20.0):
        with SimRig(tilted(clean_cfg, pitch), 1) as rig:
            rig.step(volts)
            ends[pitch] = rig.module_ends_mm()[0]
    # positive: the free end away from the camera (+y); the image-plane position hardly moves
    assert ends[20.0][1] - ends[0.0][1] > 40 and ends[-20.0][1] - ends[0.0][1] < -40
    assert abs(ends[20.0][0] - ends[0.0][0]) < 5


def test_level_and_tilted_captures_of_one_voltage_share_a_base(tmp_path, clean_cfg, monkeypatch):
    plan = grid_plan(5.0, 5.0, 0)[:3]  # three grid voltages
    with SimRig(clean_cfg, 1) as level:
        capture_set(plan, tmp_path / "grid", lambda n: level, "level")
    with SimRig(tilted(clean_cfg, 20.0), 1) as rig:
        capture_set(plan[1:], tmp_path / "tilted" / pitch_dir(20.0), lambda n: rig, "tilted")
    frame = {"kind": "canonical", "window_frac": 0.18, "base_y": 0.12, "band_frac": 0.05, "keep_dilate_frac": 0.03}
    patches = {"size": 96, "margin": 0.15, "feather": 0.12}
    maskset, report = build([tmp_path / "grid", tmp_path / "tilted"], tmp_path, "oracle", patches, frame)
    assert report["samples"] == 5 and report["unformed"] == 0
    assert maskset.ids == ["grid_00000", "grid_00001", "grid_00002", "pitch_+20/grid_00001", "pitch_+20/grid_00002"]
    assert maskset.base.tolist() == [0, 1, 2, 1, 2]
    assert np.allclose(maskset.volts[3], maskset.volts[1])
    assert (maskset.masks[3] != maskset.masks[1]).any()  # the tilt shows
    with pytest.raises(FileNotFoundError, match="manifest"):
        build([tmp_path / "nothing"], tmp_path, "oracle", patches, frame)
    # the side camera's captures of the same samples, level and tilted, give every pair its 4th channel
    side_cfg = copy.deepcopy(clean_cfg)
    side_cfg["camera"]["side_view"] = True
    with SimRig(side_cfg, 1) as level:
        capture_set(plan, tmp_path / "side_grid", lambda n: ViewOf(level, "side"), "level")
    with pytest.raises(FileNotFoundError, match="pitch_\\+20/grid_00001"):
        add_side_channel(maskset, [tmp_path / "side_grid"], "oracle", tmp_path)
    with SimRig(tilted(side_cfg, 20.0), 1) as rig:
        capture_set(plan[1:], tmp_path / "side_tilted" / pitch_dir(20.0), lambda n: ViewOf(rig, "side"), "tilted")
    two_view, report = add_side_channel(maskset, [tmp_path / "side_grid", tmp_path / "side_tilted"], "oracle", tmp_path)
    assert two_view.masks.shape[1] == 4 and two_view.ids == maskset.ids and report["unformed"] == 0
    side = two_view.masks[:, 3]
    assert side.any(axis=(1, 2)).all() and (side[3] != side[1]).any()  # the side view sees the pitch in its plane
    # perceived in two worker processes, both sets come out the same
    monkeypatch.setenv("PIPELINE_WORKERS", "2")
    monkeypatch.setattr(mask_dataset, "MIN_IMAGES_PER_WORKER", 1)
    monkeypatch.setattr(side_channel, "MIN_IMAGES_PER_WORKER", 1)
    again, _ = build([tmp_path / "grid", tmp_path / "tilted"], tmp_path, "oracle", patches, frame)
    assert again.ids == maskset.ids and np.array_equal(again.masks, maskset.masks)
    both, _ = add_side_channel(again, [tmp_path / "side_grid", tmp_path / "side_tilted"], "oracle", tmp_path)
    assert np.array_equal(both.masks, two_view.masks) and both.meta == two_view.meta


def test_the_side_view_is_refused_before_capturing_on_a_rig_without_one(tmp_path):
    from src.stages.capture_tilted import run_capture_tilted

    capture = {"rig": "hardware", "grid_step_v": 5.0, "seed": 0}
    with pytest.raises(ValueError, match="side_view: false"):
        run_capture_tilted(capture, {"pitch_deg": [10], "seed": 0, "side_view": True}, tmp_path)
    assert not any(tmp_path.iterdir())
