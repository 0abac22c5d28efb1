"""The secant servo: from the network's own steps it learns what each module's voltages do to its masks, and
then corrects the network where the image can judge it."""

import numpy as np
import pytest

from src.control.servo import SecantServo, fit_sensitivity, patch_features
from tests.test_experiments_support import run_extra_variant

pytest_plugins = ["tests.test_experiments_support"]  # tiny_models

V_MAX = 5.0


def test_features_are_centroid_and_root_area_in_image_pixels():
    masks = np.zeros((2, 1, 8, 8), bool)
    masks[0, 0, 2:4, 4:8] = True  # rows 2-3, columns 4-7: centroid (6, 3) patch px, area 8
    feats = patch_features(masks, np.array([2.0, 2.0]))
    assert feats[0] == pytest.approx([12.0, 6.0, 2 * np.sqrt(8)])
    assert np.isnan(feats[1]).all()  # an empty mask has no features


def test_the_sensitivity_fit_recovers_a_linear_module_and_skips_unseen_rows():
    rng = np.random.default_rng(0)
    jac = rng.normal(size=(4, 3))
    dv = rng.normal(size=(6, 3))
    ds = dv @ jac.T
    ds[:, 3] = np.nan
    fit = fit_sensitivity(ds, dv, np.ones(6), ridge=1e-9)
    assert fit[:3] == pytest.approx(jac[:3], abs=1e-5)
    assert np.isnan(fit[3]).all()


def _chain(steps: int, servo: SecantServo | None, bias: float = 0.8):
    """Three modules whose features are linear in their voltages (center muscle barely visible, like a bend in
    depth), driven by a 'network' whose fixed point is off the target by `bias` volts on every muscle."""
    rng = np.random.default_rng(1)
    jacs = [np.column_stack([rng.normal(0, 8, 9), rng.normal(0, 0.05, 9), rng.normal(0, 8, 9)]) for _ in range(3)]
    target_v = np.array([[3.0, 2.0, 0.5], [0.5, 1.0, 3.5], [2.5, 2.5, 1.0]])
    feats = lambda v: np.stack([j @ vi for j, vi in zip(jacs, v, strict=True)])  # noqa: E731
    target = feats(target_v)
    v = np.zeros((3, 3))
    for _ in range(steps):
        net = np.clip(v + 0.7 * (target_v + bias - v), 0, V_MAX)
        v = net if servo is None else servo.step(feats(v), target, v, net)
        assert ((v >= 0) & (v <= V_MAX)).all()
    return v, target_v


def test_the_servo_removes_the_networks_bias_where_the_image_shows_it():
    alone, target_v = _chain(8, None)
    servoed, _ = _chain(8, SecantServo(V_MAX, after_steps=3, gain=0.5, forget=0.5))
    visible = [0, 2]  # left and right muscles; the center one moves the features by 0.05 px per volt
    assert np.abs(alone[:, visible] - target_v[:, visible]).mean() == pytest.approx(0.8, abs=0.05)
    assert np.abs(servoed[:, visible] - target_v[:, visible]).mean() < 0.1
    # where the image cannot judge, the network's prior is kept, bias and all
    assert np.abs(servoed[:, 1] - alone[:, 1]).max() < 0.3


def test_before_after_steps_the_network_alone_commands():
    servo = SecantServo(V_MAX, after_steps=3)
    v, net = np.zeros((1, 3)), np.full((1, 3), 2.0)
    for _ in range(3):
        excited = servo.step(np.zeros((1, 9)), np.ones((1, 9)), v, net)
        assert np.count_nonzero(excited - net) == 1 and np.abs(excited - net).max() == pytest.approx(0.5)
    servo.reset()
    assert servo.history == []


@pytest.mark.parametrize("key, value", [("after_steps", 0), ("gain", 1.5), ("forget", 0.0), ("max_step_v", 9.0),
                                        ("visible_px_per_v", -1.0), ("excite_v", 3.0)])
def test_a_setting_out_of_range_is_refused_by_name(key, value):
    with pytest.raises(ValueError, match=f"servo.{key}"):
        SecantServo(V_MAX, **{key: value})


def test_ours_servo_runs_an_experiment_on_the_sim(tiny_models, tmp_path):
    """The variant composes from conf/controller/ours_servo.yaml, its network steps come first, then the servo's."""
    rows = run_extra_variant("ours_servo", tiny_models, tmp_path / "out")
    first = np.array(rows[1]["volts"].split(";"), float)
    assert np.count_nonzero(first) >= 2  # the first step: ours' command, one muscle per module nudged
