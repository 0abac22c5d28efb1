"""Step acceptance: a step that moved the robot's outline away from the target's is taken back."""

import numpy as np
import pytest

from src.control import build_controller, run_episode
from src.control.backtrack import StepBacktrack, silhouette_discrepancy
from src.rig.sim import SimRig
from tests.test_experiments_support import run_extra_variant, write_constant_controller

pytest_plugins = ["tests.test_experiments_support"]  # tiny_models

V_MAX = 5.0


def test_the_discrepancy_is_one_minus_the_iou_of_the_robots_outline():
    a = np.zeros((2, 4, 4), bool)
    assert silhouette_discrepancy(a, a) == 0.0  # both empty
    a[0, :2] = True  # module 1: 8 px
    b = np.zeros_like(a)
    b[0, 1:3] = True  # 8 px, 4 shared
    assert silhouette_discrepancy(a, a) == 0.0
    assert silhouette_discrepancy(a, b) == pytest.approx(8 / 12)
    b[1, :3] = True  # module 2 covering module 1's rows: the outline counts a pixel once, whatever module has it
    assert silhouette_discrepancy(a, b) == pytest.approx(4 / 12)
    with pytest.raises(ValueError, match="4x4 px, the target image 4x3"):
        silhouette_discrepancy(a, b[:, :, :3])


def test_a_worse_image_restarts_from_the_best_state_half_as_far_each_time():
    bt = StepBacktrack(V_MAX, warmup_steps=0, tolerance=0.02, shrink=0.5)
    v0, v_hat = np.zeros((1, 3)), np.full((1, 3), 4.0)
    np.testing.assert_allclose(bt.accept(0.5, v0, v_hat, gain=0.5), 2.0)  # the network's step: 0 + 0.5 · 4
    assert not bt.worse(0.505)  # within the tolerance
    assert bt.worse(0.6)
    np.testing.assert_allclose(bt.take_back(), 1.0)  # from 0, a quarter of the way: half the step before
    np.testing.assert_allclose(bt.take_back(), 0.5)  # and again
    assert bt.taken_back == 2
    np.testing.assert_allclose(bt.accept(0.3, np.full((1, 3), 0.5), v_hat, gain=0.5), 0.5 + 0.125 * 3.5)
    bt.reset()
    assert bt.best is None and bt.scale == 1.0 and not bt.worse(10.0)


def test_the_warmup_steps_are_never_judged():
    bt = StepBacktrack(V_MAX, warmup_steps=2)
    v, v_hat = np.zeros((1, 3)), np.full((1, 3), 4.0)
    for discrepancy in (0.5, 0.9):  # the start, then a first step that bent the wrong way: both the network's
        assert not bt.worse(discrepancy)
        v = bt.accept(discrepancy, v, v_hat, gain=0.5)
    assert bt.best is None
    v = bt.accept(0.4, v, v_hat, gain=0.5)  # the first judged state
    assert bt.best.discrepancy == 0.4 and bt.worse(0.45) and not bt.worse(0.3)


def test_the_last_command_returns_to_the_best_image_seen_warmup_included():
    bt = StepBacktrack(V_MAX, warmup_steps=2, end_at_best_below=0.5)
    v_hat = np.full((1, 3), 4.0)
    seen = [(0.9, 0.0), (0.2, 1.0), (0.5, 2.0), (0.4, 3.0)]  # (discrepancy, volts): the start, the warm-up, judged
    for discrepancy, v in seen:
        bt.accept(discrepancy, np.full((1, 3), v), v_hat, gain=0.5)
    assert bt.best.discrepancy == 0.4 and bt.best_seen[0] == 0.2  # the warm-up's dip is not a judged state
    np.testing.assert_allclose(bt.take_back(last=True), 1.0)  # the last command: back to the dip's volts
    np.testing.assert_allclose(bt.accept(0.1, np.full((1, 3), 3.5), v_hat, gain=0.5, last=True), 3.5)  # here
    assert bt.taken_back == 0  # going back to the best image is no taken-back step


@pytest.mark.parametrize("end_at_best_below", [0.0, 0.2])
def test_without_an_overlapping_best_image_the_last_step_is_the_networks(end_at_best_below):
    """Off (0), or the best image's outline too far from the target's (a distorted view): a step like any other."""
    bt = StepBacktrack(V_MAX, warmup_steps=2, end_at_best_below=end_at_best_below)
    v_hat = np.full((1, 3), 4.0)
    for discrepancy, v in [(0.9, 0.0), (0.8, 1.0), (0.85, 2.0)]:
        last = bt.accept(discrepancy, np.full((1, 3), v), v_hat, gain=0.5, last=v == 2.0)
    np.testing.assert_allclose(last, 2.0 + 0.5 * 2.0)
    assert bt.worse(0.9)
    np.testing.assert_allclose(bt.take_back(last=True), 2.0 + 0.25 * 2.0)  # from the best state, half as far


@pytest.mark.parametrize("key, value", [("warmup_steps", -1), ("warmup_steps", 1.5), ("tolerance", -0.1),
                                        ("shrink", 0.0), ("shrink", 1.0),
                                        ("end_at_best_below", -0.1), ("end_at_best_below", 1.5)])
def test_a_setting_out_of_range_is_refused_by_name(key, value):
    with pytest.raises(ValueError, match=f"backtrack: {key}"):
        StepBacktrack(V_MAX, **{key: value})


def test_the_controller_takes_back_a_step_that_moved_the_outline_away(tmp_path, clean_cfg):
    with SimRig(clean_cfg, 1) as rig:
        target, rest, away = rig.step([[0, 2, 4]]), rig.step([[0, 0, 0]]), rig.step([[4, 2, 0]])
    write_constant_controller(tmp_path / "c.pt", 4.0, gain=0.5)
    variant = {"kind": "learned", "checkpoint": "c.pt", "perception": "oracle", "reconstruct": False,
               "backtrack": {"warmup_steps": 0, "tolerance": 0.02, "shrink": 0.5}}
    ctl = build_controller("ours_backtrack", variant, models_dir=tmp_path, v_max=V_MAX)
    ctl.set_target(target, 1)
    first = ctl.step(rest, np.zeros((1, 3)))
    assert not first.taken_back and first.discrepancy > 0
    np.testing.assert_allclose(first.volts, 2.0, atol=1e-5)
    back = ctl.step(away, first.volts)  # the leftward bend lies farther from a rightward target than the rest
    assert back.taken_back and back.discrepancy > first.discrepancy
    np.testing.assert_allclose(back.volts, 1.0, atol=1e-5)  # from the rest, half the step
    again = ctl.step(target, back.volts)  # at the target: the best state, a step from there
    assert not again.taken_back and again.discrepancy < first.discrepancy
    with pytest.raises(ValueError, match="servo and backtrack"):
        build_controller("both", {**variant, "servo": {}}, models_dir=tmp_path, v_max=V_MAX)
    with pytest.raises(ValueError, match="backtrack must be a mapping"):
        build_controller("bad", {**variant, "backtrack": {"gain": 1.0}}, models_dir=tmp_path, v_max=V_MAX)


def test_the_run_ends_at_the_best_image_the_controller_saw(tmp_path, clean_cfg):
    """run_episode marks the last command, and the judge makes it the volts of the lowest discrepancy seen."""
    with SimRig(clean_cfg, 1) as rig:
        target = rig.step([[0, 2, 4]])
    write_constant_controller(tmp_path / "c.pt", 4.0, gain=0.5)
    variant = {"kind": "learned", "checkpoint": "c.pt", "perception": "oracle", "reconstruct": False,
               "backtrack": {"warmup_steps": 2, "tolerance": 0.02, "shrink": 0.5, "end_at_best_below": 1.0}}
    ctl = build_controller("ours_backtrack", variant, models_dir=tmp_path, v_max=V_MAX)
    ctl.set_target(target, 1)
    seen = []
    with SimRig(clean_cfg, 1) as rig:
        run_episode(rig, ctl, 4, on_step=seen.append)
    steps = [r.result for r in seen[1:]]
    best = min(range(1, 4), key=lambda t: steps[t].discrepancy)  # the images after the start: steps 1..3 saw them
    np.testing.assert_allclose(steps[-1].volts, steps[best - 1].volts)  # the last command: the volts of that image


def test_ours_backtrack_runs_an_experiment_on_the_sim(tiny_models, tmp_path):
    """The variant composes from conf/controller/ours_backtrack.yaml and each step's discrepancy is in steps.csv."""
    rows = run_extra_variant("ours_backtrack", tiny_models, tmp_path / "out")
    assert rows[0]["discrepancy"] == "" and rows[0]["taken_back"] == ""
    assert all(0.0 <= float(r["discrepancy"]) <= 1.0 and r["taken_back"] in {"0", "1"} for r in rows[1:])
