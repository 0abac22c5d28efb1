"""The whole-body control step and loop: gain, clipping, NaN handling, skipping, venting, the baseline."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
import torch

from src.control import ModuleCountError, TargetError, WholeBodyController, build_controller, run_episode
from src.control.ibvs import BroydenIBVS, mask_features
from src.control.perception import FramePerception
from src.experiments.metrics import image_mse
from src.learning.models import MaskFiller, VoltageEstimator
from src.perception.extractor import PatchConfig
from src.perception.pipeline import Observation
from src.rig.sim import SimRig
from tests.test_experiments_support import PATCH, RecordingSim, write_constant_controller, write_reconstructor

ORACLE = FramePerception("oracle", patch=PatchConfig.from_dict(PATCH))


@pytest.fixture(scope="module")
def frames(clean_cfg):
    """Target (rightward) and rest frames of a 1-module sim robot."""
    with SimRig(clean_cfg, 1) as rig:
        return rig.step([[0, 2, 4]]), rig.step([[0, 0, 0]])


def constant(tmp_path: Path, v_hat, gain: float = 0.5, **kw) -> WholeBodyController:
    """A controller that always estimates v_hat; a NaN estimate is put in after loading (a checkpoint holding
    NaN weights is refused at load)."""
    finite = np.isfinite(v_hat).all()
    predictor = VoltageEstimator.load(write_constant_controller(tmp_path / "c.pt", v_hat if finite else 0.0, gain=gain))
    if not finite:
        with torch.no_grad():
            predictor.model.head[-1].bias.fill_(float("nan"))
    return WholeBodyController(ORACLE, predictor, **kw)


def test_update_applies_gain_toward_the_estimate(tmp_path, frames):
    target, rest = frames
    ctl = constant(tmp_path, [4.0, 2.0, 1.0])
    ctl.set_target(target, n_modules=1)
    out = ctl.step(rest, np.zeros((1, 3)))
    np.testing.assert_allclose(out.v_hat, [[4.0, 2.0, 1.0]], atol=1e-5)
    np.testing.assert_allclose(out.volts, [[2.0, 1.0, 0.5]], atol=1e-5)  # K = 0.5 from the checkpoint
    np.testing.assert_allclose(ctl.step(rest, out.volts).volts, [[3.0, 1.5, 0.75]], atol=1e-5)
    slow = constant(tmp_path, [4.0, 2.0, 1.0], gain=0.5)
    slow.gain = 0.25
    slow.set_target(target, 1)
    np.testing.assert_allclose(slow.step(rest, np.zeros((1, 3))).volts, [[1.0, 0.5, 0.25]], atol=1e-5)
    assert set(out.timing_ms) >= {"perception_ms", "reconstruct_ms", "predict_ms", "compute_ms"}


def test_variant_gain_overrides_the_checkpoint(tmp_path, frames):
    write_constant_controller(tmp_path / "controller_paper.pt", 4.0)
    variant = {"kind": "learned", "checkpoint": "controller_paper.pt", "perception": "oracle", "reconstruct": False,
               "gain": 0.25}
    ctl = build_controller("paper", variant, models_dir=tmp_path, v_max=5.0)
    ctl.set_target(frames[0], 1)
    np.testing.assert_allclose(ctl.step(frames[1], np.zeros((1, 3))).volts, [[1.0, 1.0, 1.0]], atol=1e-5)
    with pytest.raises(ValueError, match="unknown keys \\['gian'\\]"):
        build_controller("paper", {**variant, "gian": 1}, models_dir=tmp_path, v_max=5.0)
    without = {k: v for k, v in variant.items() if k != "reconstruct"}
    with pytest.raises(ValueError, match="controller 'paper': missing keys \\['reconstruct'\\]"):
        build_controller("paper", without, models_dir=tmp_path, v_max=5.0)
    with pytest.raises(ValueError, match="V_max"):
        build_controller("paper", variant, models_dir=tmp_path, v_max=4.0)


@pytest.mark.parametrize(("v_hat", "start", "expected"), [
    (9.0, 4.0, 5.0),     # 4 + 0.5 (9 - 4) = 6.5, clipped to V_max
    (-3.0, 1.0, 0.0),    # 1 + 0.5 (-3 - 1) = -1, clipped to 0
    (float("nan"), 2.5, 2.5),  # a non-finite estimate holds the muscle where it is
])
def test_update_clips_and_holds_on_nan(tmp_path, frames, v_hat, start, expected):
    ctl = constant(tmp_path, v_hat)
    ctl.set_target(frames[0], 1)
    out = ctl.step(frames[1], np.full((1, 3), start))
    np.testing.assert_allclose(out.volts, np.full((1, 3), expected))


def test_loop_never_commands_out_of_range(tmp_path, clean_cfg, frames):
    ctl = constant(tmp_path, 9.0)
    ctl.set_target(frames[0], 1)
    seen = []
    with RecordingSim(clean_cfg, 1) as rig:
        run_episode(rig, ctl, 4, initial_volts=0.0, on_step=seen.append)
    # the controller's own commands, before the rig's clipping (which would hide an out-of-range one)
    asked = np.array([r.result.volts for r in seen[1:]])
    np.testing.assert_allclose(asked[:, 0, 0], [4.5, 5.0, 5.0, 5.0])  # 0 + 0.5 (9 - 0), then 4.5 + 2.25 -> 5
    assert asked.min() >= 0.0 and asked.max() <= 5.0
    sent = np.array(rig.sent)
    np.testing.assert_allclose([c[0, 0] for c in sent if c.any()], [4.5, 5.0, 5.0, 5.0])
    assert not sent[-1].any()  # closing the rig vented it


def test_mask_drop_and_reconstruction(tmp_path, frames):
    filler = MaskFiller.load(write_reconstructor(tmp_path / "r.pt"))
    dropped = constant(tmp_path, 2.0, drop_channel=0)
    filled = constant(tmp_path, 2.0, drop_channel=0, filler=filler)
    for ctl in (dropped, filled):
        ctl.set_target(frames[0], 1)
    a, b = dropped.step(frames[1], np.zeros((1, 3))), filled.step(frames[1], np.zeros((1, 3)))
    assert a.found.tolist() == [[False, True, True]] and not a.filled.any()
    assert b.filled.tolist() == [[True, False, False]]


def test_target_checks(tmp_path, frames):
    ctl = constant(tmp_path, 2.0)
    with pytest.raises(TargetError, match="1 modules detected, the robot has 3"):
        ctl.set_target(frames[0], n_modules=3)
    blank = type(frames[0])(image=frames[0].image, volts=frames[0].volts, labels=np.zeros_like(frames[0].labels))
    with pytest.raises(TargetError, match="no modules detected"):
        ctl.set_target(blank)


def test_module_count_mismatch_skips_and_holds(tmp_path, clean_cfg, caplog):
    ctl = constant(tmp_path, 4.0)
    with RecordingSim(clean_cfg, 2) as rig:
        ctl.set_target(rig.step([[0, 2, 4]] * 2), 2)
        rig.sent.clear()
        rig.captures = 0
        rig.hide_at = {1, 2}  # the captures after steps 1 and 2 show one module: steps 2 and 3 are skipped
        seen = []
        with caplog.at_level(logging.WARNING, logger="src.control.loop"):
            run_episode(rig, ctl, 5, max_skipped_steps=3, on_step=seen.append)
    skipped = [r.step for r in seen if r.result is not None and r.result.skipped]
    assert skipped == [2, 3]
    assert sum("skipped" in m and "holding the voltages" in m for m in caplog.messages) == 2
    volts = [r.volts[0, 0] for r in seen]
    np.testing.assert_allclose(volts, [0.0, 2.0, 2.0, 2.0, 3.0, 3.5])  # held through the skipped steps


def test_module_count_mismatch_ends_the_run_and_vents(tmp_path, clean_cfg):
    ctl = constant(tmp_path, 4.0)
    with RecordingSim(clean_cfg, 2) as rig:
        ctl.set_target(rig.step([[0, 2, 4]] * 2), 2)
        rig.captures, rig.hide_from = 0, 2
        with pytest.raises(ModuleCountError, match="max_skipped_steps = 2"):
            run_episode(rig, ctl, 10, max_skipped_steps=2)
        assert not rig.sent[-1].any() and not rig.volts.any()  # vented at once, before the rig closes
        assert max(float(v.max()) for v in rig.sent) <= 5.0


def test_mask_features_are_image_centroids():
    masks = np.zeros((1, 3, 10, 10), bool)
    masks[0, 0, 2:4, 1:3] = True  # centroid (2, 3) in patch px, area 4
    masks[0, 2, :, 9] = True
    obs = Observation(np.zeros((1, 4)), np.array([[100.0, 50.0, 20.0]]), np.zeros((1, 10, 10, 3), np.uint8),
                      masks, np.array([[True, False, True]]))
    f = mask_features(obs)  # window: x0 100, y0 50, 20 px side -> 2 image px per patch px
    np.testing.assert_allclose(f[0, 0], [100 + 2 * 2.0, 50 + 2 * 3.0, 2 * 2.0])
    assert np.isnan(f[0, 1]).all()
    np.testing.assert_allclose(f[0, 2, :2], [100 + 2 * 9.5, 50 + 2 * 5.0])


def test_ibvs_baseline_reaches_a_one_module_target(clean_cfg):
    ctl = BroydenIBVS(ORACLE, 5.0, gain=0.5, probe_v=2.0, damping=1.0, max_step_v=1.5, name="ibvs")
    with RecordingSim(clean_cfg, 1) as rig:
        target = rig.step([[0, 2, 4]])
        ctl.set_target(target, 1)
        seen = []
        episode = run_episode(rig, ctl, 8, on_step=seen.append)
    assert episode.probe_captures == 3
    first, last = seen[0].frame, seen[-1].frame
    nmse = image_mse(target.image, last.image) / image_mse(target.image, first.image)
    tip0, tip = (np.linalg.norm(f.tip_mm - target.tip_mm) for f in (first, last))
    assert nmse < 0.6 and tip < 0.7 * tip0, (nmse, tip0, tip)
    asked = np.array([r.result.volts for r in seen[1:]])  # before the rig's clipping
    assert asked.min() >= 0.0 and asked.max() <= 5.0


def test_ibvs_probe_stays_inside_the_voltage_range_with_a_large_probe(clean_cfg):
    ctl = BroydenIBVS(ORACLE, 5.0, gain=0.5, probe_v=3.0, name="ibvs")
    with RecordingSim(clean_cfg, 1) as rig:
        ctl.set_target(rig.step([[0, 2, 4]]), 1)
        start = rig.step([[2.5, 2.5, 2.5]])
        rig.sent.clear()
        ctl.prepare(rig, start, np.full((1, 3), 2.5))
    # neither +3 nor -3 fits around 2.5 V: each muscle is probed by the room it has (+2.5 V), not clipped
    assert [v.tolist() for v in rig.sent[:-1]] == [[[5.0, 2.5, 2.5]], [[2.5, 5.0, 2.5]], [[2.5, 2.5, 5.0]]]
    assert np.abs(ctl.jacobian).sum(0).min() > 0


def test_two_view_controller_adds_side_silhouettes_and_skips_a_side_miscount(tmp_path, clean_cfg):
    from src.config import deep_merge
    from src.core import labels as L
    from src.perception.frames import FrameConfig

    predictor = VoltageEstimator.load(write_constant_controller(tmp_path / "c.pt", 1.0, variant="ours_2view"))
    with pytest.raises(ValueError, match="canonical frame"):
        WholeBodyController(ORACLE, predictor)  # box patches for a canonical-frame network
    frame = FrameConfig.from_dict(predictor.meta["frame"])
    with pytest.raises(ValueError, match="side module segmenter"):
        WholeBodyController(FramePerception("oracle", patch=PatchConfig.from_dict(PATCH), frame=frame), predictor)
    ctl = WholeBodyController(FramePerception("oracle", patch=PatchConfig.from_dict(PATCH), frame=frame,
                                              side_frame=frame), predictor)
    with SimRig(deep_merge(clean_cfg, {"camera": {"side_view": True}}), 2) as rig:
        ctl.set_target(rig.step([[0, 4, 0]] * 2), 2)
        assert ctl.target_masks.shape[1] == 4 and ctl.target_masks[:, 3].reshape(2, -1).any(1).all()
        current = rig.step([[0, 0, 0]] * 2)
        out = ctl.step(current, np.zeros((2, 3)))
        assert not out.skipped and np.allclose(out.v_hat, 1.0)  # delta prediction: v + 1 V
        current.view_labels["side"][L.module_mask(current.view_labels["side"], 1)] = 0
        out = ctl.step(current, np.full((2, 3), 2.0))
        assert out.skipped and "side view shows 1" in out.reason and np.all(out.volts == 2.0)


def test_a_reconstructor_from_another_frame_is_refused(tmp_path):
    from src.perception.frames import FrameConfig

    predictor = VoltageEstimator.load(write_constant_controller(tmp_path / "c.pt", 1.0, variant="ours"))
    perception = FramePerception("oracle", patch=PatchConfig.from_dict(PATCH),
                                 frame=FrameConfig.from_dict(predictor.meta["frame"]))
    with pytest.raises(ValueError, match="another frame"):
        WholeBodyController(perception, predictor, filler=MaskFiller.load(write_reconstructor(tmp_path / "r.pt")))
    same = write_reconstructor(tmp_path / "r2.pt", frame=predictor.meta["frame"])
    assert WholeBodyController(perception, predictor, filler=MaskFiller.load(same)).frame.kind == "canonical"


def test_rebase_target_recuts_a_target_patch_on_the_current_base_line():
    import cv2

    from src.control.controller import rebase_target
    from src.perception.frames import canonical_matrix

    image = np.zeros((300, 300), np.uint8)
    image[100:180, 146:154] = 1  # a module hanging straight down from its base point (150, 100)
    level = canonical_matrix(np.array([150.0, 100.0]), 0.0, 100.0, 96, 0.12)
    turned = canonical_matrix(np.array([150.0, 100.0]), np.radians(10.0), 100.0, 96, 0.12)
    target = cv2.warpAffine(image, level, (96, 96), flags=cv2.INTER_NEAREST).astype(bool)[None, None]
    want = cv2.warpAffine(image, turned, (96, 96), flags=cv2.INTER_NEAREST).astype(bool)
    mount = canonical_matrix(np.array([150.0, 20.0]), 0.0, 100.0, 96, 0.12)  # module 1, level in both images
    two = np.concatenate([target, target])
    got = rebase_target(two, np.stack([mount, level]), np.stack([mount, turned]), 0.12)
    assert (got[1, 0] & want).sum() / (got[1, 0] | want).sum() > 0.9 and (got[1, 0] ^ target[0, 0]).sum() > 50
    np.testing.assert_array_equal(got[0], target[0])  # module 1 hangs from the mount: never turned
    np.testing.assert_array_equal(rebase_target(two, np.stack([mount, level]), np.stack([mount, level]), 0.12), two)
    # a camera rolled by 10° since the target turns the mount's line too: no module is asked to turn
    rolled = canonical_matrix(np.array([150.0, 20.0]), np.radians(10.0), 100.0, 96, 0.12)
    kept = rebase_target(two, np.stack([mount, level]), np.stack([rolled, turned]), 0.12)
    assert (kept ^ two).sum() <= 4


def test_target_in_current_base_turns_only_the_modules_below_a_turned_one(tmp_path, clean_cfg):
    from src.control.controller import rebase_target
    from src.perception.frames import FrameConfig

    predictor = VoltageEstimator.load(write_constant_controller(tmp_path / "c.pt", 0.0, variant="ours", gain=1.0))
    with pytest.raises(ValueError, match="canonical frames"):
        WholeBodyController(ORACLE, VoltageEstimator.load(write_constant_controller(tmp_path / "box.pt", 0.0)),
                            target_in_current_base=True)
    perception = FramePerception("oracle", patch=PatchConfig.from_dict(PATCH),
                                 frame=FrameConfig.from_dict(predictor.meta["frame"]))
    ctl = WholeBodyController(perception, predictor, target_in_current_base=True)
    seen = []
    estimate = predictor.estimate
    predictor.estimate = lambda current, target, volts: seen.append(target) or estimate(current, target, volts)
    with SimRig(clean_cfg, 2) as rig:
        ctl.set_target(rig.step([[0, 2, 4], [0, 0, 0]]), 2)  # module 1 bends in the image plane
        current = rig.step([[0, 0, 0]] * 2)
        ctl.step(current, np.zeros((2, 3)))
    target = seen[0]
    np.testing.assert_array_equal(target[0], ctl.target_masks[0])  # module 1: the mount is level in both
    assert (target[1] ^ ctl.target_masks[1]).sum() > 50  # module 2: recut on the current, level base line
    obs = perception.observe(current, 2)
    np.testing.assert_array_equal(target, rebase_target(ctl.target_masks, ctl.target.matrices, obs.matrices,
                                                        ctl.frame.base_y))


def test_null_step_weight_removes_a_context_bias_and_keeps_the_target_a_fixed_point(tmp_path, frames):
    target, rest = frames
    write_constant_controller(tmp_path / "c.pt", 0.0, gain=1.0)
    variant = {"kind": "learned", "checkpoint": "c.pt", "perception": "oracle", "reconstruct": False,
               "null_step_weight": 1.0}
    ctl = build_controller("ours", variant, models_dir=tmp_path, v_max=5.0)
    calls = []

    def biased(current, target, volts):  # reads the mask difference, plus a bias from the context
        calls.append(len(current))
        diff = (target.sum(axis=(1, 2, 3)) - current.sum(axis=(1, 2, 3)))[:, None] / 1000.0
        return volts + 0.7 + diff * np.array([1.0, -1.0, 0.0])

    ctl.predictor.estimate = biased
    ctl.set_target(target, 1)
    volts = np.full((1, 3), 2.0)
    at_target = ctl.step(target, volts)
    np.testing.assert_allclose(at_target.v_hat, volts)  # without the subtraction: 2.7 V everywhere
    assert calls == [2]  # the step and the null step share one batch
    away = ctl.step(rest, volts)
    obs, goal = ctl.perception.observe(rest, 1), ctl.target_masks
    expected = (goal.sum() - obs.masks.sum()) / 1000.0
    np.testing.assert_allclose(away.v_hat, volts + [[expected, -expected, 0.0]], atol=1e-9)
    assert abs(expected) > 0.05
    ctl.null_step_weight = 0.5  # half the bias stays
    np.testing.assert_allclose(ctl.step(target, volts).v_hat, volts + 0.35)


def test_gain_decay_shrinks_each_step_and_restarts_with_a_new_target(tmp_path, frames):
    target, rest = frames
    ctl = constant(tmp_path, 4.0, gain=0.5, gain_decay_steps=2.0)
    ctl.set_target(target, 1)
    v, steps = np.zeros((1, 3)), []
    for _ in range(3):
        new = ctl.step(rest, v).volts
        steps.append(float((new - v)[0, 0]))
        v = new
    # K_t = 0.5 / (1 + t / 2): 0.5, 1/3, 1/4 of the remaining 4 − v
    np.testing.assert_allclose(steps, [2.0, 2.0 / 3.0, 1.0 / 3.0], atol=1e-5)
    ctl.set_target(target, 1)
    np.testing.assert_allclose(ctl.step(rest, np.zeros((1, 3))).volts, np.full((1, 3), 2.0), atol=1e-5)
    with pytest.raises(ValueError, match="gain_decay_steps = 0"):
        constant(tmp_path, 4.0, gain_decay_steps=0)
