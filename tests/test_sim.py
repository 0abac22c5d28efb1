"""The simulated rig: calibration against the paper's robot, and ground truth that matches the pixels."""

from __future__ import annotations

import numpy as np
import pytest

from src.config import load_rig_config
from src.core import labels as L
from src.experiments.metrics import image_mse
from src.rig.sim import SimRig, calibrate
from src.rig.sim_model import CLOTH_RGBA, MUSCLE_RGBA


@pytest.fixture(scope="module")
def calibration(rig_cfg):
    return calibrate(rig_cfg)


def test_calibration_matches_the_paper_robot(calibration):
    assert 13.0 <= calibration["bend_deg_1module_5V"] <= 17.0  # ≈15° per module
    assert 0.10 <= calibration["shortening_frac_1module_all_5V"] <= 0.20
    assert 60.0 <= calibration["bend_deg_total_5modules_5V"] <= 75.0
    assert 10.0 <= calibration["tip_shift_mm_payload_5modules"] <= 150.0  # tens of mm
    assert calibration["bend_deg_total_5modules_5V_payload"] < calibration["bend_deg_total_5modules_5V"]


def test_static_solve_is_an_equilibrium(rig_cfg):
    rig = SimRig(rig_cfg, 3)
    rig.apply([[5, 0, 2], [0, 3, 0], [1, 1, 4]])
    rig.settle()
    residual = rig._residual(rig.data.qpos.copy())
    assert np.abs(residual).max() < 1e-6
    # the transient solver comes to rest at the same pose
    cfg = {**rig_cfg, "physics": {**rig_cfg["physics"], "solver": "transient", "transient_s": 6.0}}
    dyn = SimRig(cfg, 3)
    dyn.apply(rig.volts)
    dyn.settle()
    assert np.abs(dyn.backbone_mm() - rig.backbone_mm()).max() < 1.0


def _rgb(rgba: str) -> np.ndarray:
    return np.array([float(v) for v in rgba.split()[:3]]) * 255


def test_ground_truth_labels_match_rendered_pixels(clean_cfg):
    with SimRig(clean_cfg, 5) as rig:
        frame = rig.step(np.tile([4.0, 0.5, 2.0], (5, 1)))
    img, lab = frame.image.astype(float), frame.labels
    assert lab.shape == img.shape[:2]
    assert L.modules_present(lab) == [0, 1, 2, 3, 4]
    muscle = (lab >= 1) & (lab < L.PLATE)
    # muscle pixels carry the muscle's hue (orange: R > G > B), background pixels the cloth's
    r, g, b = img[muscle].T
    assert np.mean((r > g) & (g > b)) > 0.98
    cloth = lab == 0
    grey = np.ptp(img[cloth], axis=1)
    assert np.mean(grey < 12) > 0.99 and np.percentile(img[cloth], 1) > 100  # plain grey-white cloth
    plates = (lab >= L.PLATE) & (lab < L.PLATE + 5)
    assert img[plates].mean() < 60
    # label edges coincide with colour edges: "orange" pixels are exactly the muscle pixels
    hue_muscle = (img[..., 0] - img[..., 2]) > 30
    assert np.mean(hue_muscle == muscle) > 0.995
    assert _rgb(MUSCLE_RGBA)[0] > _rgb(MUSCLE_RGBA)[2] and np.ptp(_rgb(CLOTH_RGBA)) < 10


def test_left_center_right_as_the_camera_sees_them(clean_cfg):
    with SimRig(clean_cfg, 1) as rig:
        lab = rig.step([0, 0, 0]).labels
    xs = [np.nonzero(L.muscle_mask(lab, 0, c))[1].mean() for c in range(3)]
    assert xs[0] < xs[1] < xs[2]


def test_bending_directions(clean_cfg):
    """Left muscle pulls the tip to image-left; right to image-right; centre away from the camera."""
    tips = {}
    for name, v in {"rest": [0, 0, 0], "left": [5, 0, 0], "center": [0, 5, 0], "right": [0, 0, 5]}.items():
        with SimRig(clean_cfg, 2) as rig:
            rig.apply(np.tile(v, (2, 1)))
            rig.settle()
            tips[name] = rig.backbone_mm()[-1]
    assert tips["left"][0] < tips["rest"][0] - 20 < tips["right"][0] - 40
    assert tips["center"][1] > tips["rest"][1] + 20  # +y is away from the camera


def test_captures_are_deterministic_per_seed(rig_cfg):
    def shot(seed: int) -> np.ndarray:
        with SimRig(rig_cfg, 2) as rig:
            rig.reseed(seed)
            return rig.step([1, 2, 3, 3, 2, 1]).image

    a, b, c = shot(7), shot(7), shot(8)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    noise = np.abs(a.astype(int) - c.astype(int))
    assert 0 < noise.mean() < 4  # σ ≈ 2/255: a low noise floor for the image metric


def test_frames_per_capture_divides_the_sensor_noise(rig_cfg):
    # Two captures of one pose differ only in noise: averaging 16 frames must cut their MSE about 16×.
    def noise_mse(frames: int) -> float:
        with SimRig({**rig_cfg, "frames_per_capture": frames}, 1) as rig:
            return image_mse(rig.step([1, 2, 3]).image, rig.capture().image)

    one, sixteen = noise_mse(1), noise_mse(16)
    assert 2 < one and 10 < one / sixteen < 25  # not exactly 16: the 8-bit rounding stays (1/6 grey level²)
    with pytest.raises(ValueError, match="frames_per_capture must be an integer >= 1, got 0"):
        SimRig({**rig_cfg, "frames_per_capture": 0}, 1)


def test_perturbations(clean_cfg):
    volts = np.tile([2.0, 1.0, 3.0], (5, 1))

    def frame(**scene):
        cfg = {**clean_cfg, "scene": {**clean_cfg["scene"], **scene}}
        with SimRig(cfg, 5) as rig:
            return rig.step(volts)

    base = frame()
    dim = frame(light_gain=0.9)
    assert 0.88 < dim.image.mean() / base.image.mean() < 0.94  # the paper's room: 137.65 -> 125.25
    assert np.array_equal(dim.labels, base.labels)
    obstacle = frame(obstacle={"pos_mm": [250, -150, -500], "size_mm": [60, 60, 150]})
    assert (obstacle.labels == L.OBSTACLE).sum() > 500
    moved = frame(feedback_affine={"tx_px": 15, "ty_px": 25, "rot_deg": 30, "ref_width_px": 1920})
    assert L.modules_present(moved.labels) == [0, 1, 2, 3, 4]
    # image and labels move together: muscle pixels of the warped label map are still muscle-coloured
    img, muscle = moved.image.astype(float), (moved.labels >= 1) & (moved.labels < L.PLATE)
    assert np.mean(img[muscle][:, 0] - img[muscle][:, 2] > 30) > 0.9
    assert not np.array_equal(moved.labels, base.labels)


def test_payload_lowers_the_tip(clean_cfg):
    def tip(payload: float) -> np.ndarray:
        cfg = {**clean_cfg, "physics": {**clean_cfg["physics"], "payload_kg": payload}}
        with SimRig(cfg, 5) as rig:
            f = rig.step(np.tile([5.0, 0, 0], (5, 1)))
            assert (f.labels == L.PAYLOAD).any() == (payload > 0)
            return f.tip_mm

    free, loaded = tip(0.0), tip(0.5)
    assert np.linalg.norm(free - loaded) > 10


def test_side_view_and_manufacturing_variability():
    cfg = load_rig_config("sim", ["camera.side_view=true", "scene.noise_std=0"])
    with SimRig(cfg, 3) as rig:
        f = rig.step(np.tile([0, 5, 0], (3, 1)))
    assert set(f.views) == {"side"} and f.views["side"].shape == f.image.shape
    assert L.modules_present(f.view_labels["side"]) == [0, 1, 2]
    same = load_rig_config("sim", ["robot.variability.stiffness_rel_std=0", "robot.variability.force_rel_std=0"])
    tips = []
    for c in (cfg, same):
        with SimRig(c, 1) as rig:
            rig.apply([5, 0, 0])
            rig.settle()
            tips.append(rig.backbone_mm()[-1])
    assert np.linalg.norm(tips[0] - tips[1]) > 0.1  # seeded spread changes the module's response


def test_side_camera_leaves_the_front_noise_alone():
    # Each camera has its own noise stream: turning the side view on must not change any front frame.
    fronts = []
    for side in ("false", "true"):
        cfg = load_rig_config("sim", [f"camera.side_view={side}", "scene.noise_std=0.02"])
        with SimRig(cfg, 1) as rig:
            fronts.append([rig.step([v, 0, 0]).image for v in (0.0, 3.0)])
    for off, on in zip(*fronts, strict=True):
        np.testing.assert_array_equal(off, on)
    assert not np.array_equal(fronts[0][0], fronts[0][1])
