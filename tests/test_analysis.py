"""The measurement scripts (scripts/) on tiny inputs."""

import json

import cv2
import numpy as np
import pytest

from scripts.mask_resolution import mask_change, sweep, table

pytest_plugins = ["tests.test_experiments_support"]  # tiny_models


def test_mask_change_counts_differing_pixels():
    a = np.zeros((3, 4, 4), np.uint8)
    b = a.copy()
    b[0, 0, :2] = 1
    b[2, 3, 3] = 1
    assert mask_change(a, a) == 0
    assert mask_change(a, b) == mask_change(b, a) == 3


def test_ground_truth_masks_show_an_in_plane_bend_more_than_a_bend_in_depth(tmp_path):
    result = sweep(step_v=2.5, frames=16, models=None, figure=tmp_path / "masks.png")
    lines = result["lines"]
    assert set(lines) == {"common", "left", "center"}
    for row in lines.values():
        assert len(row["volts"]) == 3 and len(row["oracle"]) == 2 and "learned" not in row
    # the left muscle bends the module sideways in the image; the center muscle bends it away from the camera
    assert lines["left"]["oracle"][0] > 3 * lines["center"]["oracle"][0] > 0
    assert "| left | oracle |" in table(result)
    figure = cv2.imread(str(tmp_path / "masks.png"))
    side = 2 * 96  # the patch size, drawn at twice its pixels
    assert figure.shape == (3 * 2 * side, 2 * side, 3)  # two voltages per line; patch | ground truth


def test_fixed_point_runs_start_at_the_target_and_record_the_walk_away(tmp_path):
    from scripts.fixed_point import drift
    from scripts.fixed_point import table as drift_table
    from tests.test_experiments_support import write_constant_controller, write_reconstructor

    write_constant_controller(tmp_path / "controller_paper.pt", 4.0, gain=0.5)  # believes every target is 4 V
    write_reconstructor(tmp_path / "reconstructor.pt")
    result = drift(["paper"], [1], ["backward"], steps=1, models_dir=tmp_path, perception="oracle")
    run = result["runs"]["paper_n1_backward"]
    assert run["target_volts"] == [[0.0, 4.0, 0.0]]
    first, after = run["steps"]
    assert first["module_volt_error"] == [0.0] and first["tip_plane_mm"] < 1.0  # step 0: at the target itself
    np.testing.assert_allclose(after["volts"], [[2.0, 4.0, 2.0]])  # K = 0.5 toward 4 V
    assert after["module_volt_error"] == [round(4 / 3, 3)]
    assert "| paper_n1_backward | 1.333 | 1.333 |" in drift_table(result)


def test_reachability_finds_voltages_that_make_a_known_shape_and_does_no_worse_than_open_loop():
    from scripts.reachability import _shape, best_voltages, reachability
    from scripts.reachability import table as reach_table
    from src.experiments.config import compose_config
    from src.rig.sim import SimRig

    rig = SimRig(compose_config(["rig=sim"])["rig"], 1)
    try:
        target = _shape(rig, np.array([[2.0, 0.0, 3.5]]))
        found = best_voltages(rig, target, [np.zeros((1, 3))])
    finally:
        rig.close()
    assert found["backbone_mm"] < 0.5 and found["tip_mm"] < 1.0
    assert np.allclose(found["volts"], [[2.0, 0.0, 3.5]], atol=0.15)

    result = reachability("payload", "payload", [2], ["forward"], max_evals=60)
    run = result["n2_forward"]
    assert run["open_loop"]["tip_mm"] > 2.0  # the mass bends the robot away from the target
    assert run["best"]["tip_mm"] < 0.5 * run["open_loop"]["tip_mm"]
    assert "| n2_forward |" in reach_table(result)


def test_condition_shape_puts_each_condition_beside_its_nominal_in_image_and_shape_terms():
    from scripts.condition_shape import condition_rows
    from scripts.condition_shape import table as shape_table

    def result(nmse, tip, backbone, floor=None):
        return {"final_nmse_mean": nmse, "final_tip_error_mm_mean": tip, "final_backbone_error_mm_mean": backbone,
                "condition_floor_nmse_mean": floor, "runs": 4}

    metrics = {"experiment": "perturbation", "conditions": ["nominal", "lighting", "obstacle"],
               "results": {"ours": {"5": result(0.2, 50.0, 16.0)},
                           "ours:lighting": {"5": result(0.5, 52.0, 18.0, floor=0.3), "3": result(0.1, 5.0, 2.0)}}}
    rows = condition_rows(metrics, "ours")
    assert len(rows) == 1  # no nominal runs at N = 3, no obstacle runs at all
    row = rows[0]
    assert (row["condition"], row["n_modules"], row["nmse_ratio"], row["tip_ratio"]) == ("lighting", 5, 2.5, 1.04)
    assert row["condition_floor_nmse"] == 0.3 and row["backbone_ratio"] == 1.12
    assert "| ours | lighting | 5 | 4 (nominal 4) | 0.50 (2.50×) | 0.30 | 52.0 (1.04×) | 18.0 (1.12×) |" in \
        shape_table(rows)
    with pytest.raises(KeyError, match="no series 'paper'"):
        condition_rows(metrics, "paper")


def test_target_detections_render_the_experiments_targets_and_flag_a_miss(tiny_models):
    from scripts.target_detections import found, table, target_detections

    rows = target_detections(["exp=structural", "exp.module_counts=[2]", "exp.postures=[forward,backward]",
                              "exp.random_targets.per_n=0",
                              "frames_per_capture=1"], tiny_models)
    assert [(r["n_modules"], r["posture"]) for r in rows] == [(2, "forward"), (2, "backward")]
    for r in rows:
        assert len(r["module_px"]) == 2 and min(r["module_px"]) > 500  # both modules visible in the label map
        # the tiny, untrained segmenter: N proposals kept (N + 2 scores listed), none on a module
        assert r["kept"] == 2 and len(r["scores"]) == 4
        assert len(r["module_iou"]) == 2 and max(r["module_iou"]) < 0.3 and found(r) == 0
    good = {**rows[0], "kept": 2, "module_iou": [0.9, 0.8]}
    text = table([good, {**good, "posture": "backward", "module_iou": [0.9, 0.2]},
                  {**good, "posture": "leftward", "kept": 1, "module_iou": [0.9, 0.0]}])
    assert "| 2 | forward | 2 | 2 | " in text
    assert "| 2 | backward | 2 | 1 of 2 (**missed**) |" in text  # two kept, one of them not on its own module
    assert "| 2 | leftward | 1 of 2 (**missed**) | 1 of 2 (**missed**) |" in text


def test_a_module_is_found_only_by_a_detection_of_its_own():
    from scripts.target_detections import match_modules

    top, tip = np.zeros((10, 10), bool), np.zeros((10, 10), bool)
    top[:5], tip[5:] = True, True
    half_top = np.zeros((10, 10), bool)
    half_top[:5, :5] = True
    # the top module twice (the second box over the neighbour of a foreshortened tip): the tip stays unfound
    assert match_modules(np.stack([top, half_top]), [top, tip]) == [1.0, 0.0]
    # one box over both modules serves one of them only
    assert match_modules(np.stack([top | tip, tip]), [top, tip]) == [0.5, 1.0]
    assert match_modules(np.zeros((0, 10, 10), bool), [top, tip]) == [0.0, 0.0]


def test_the_posture_table_shows_which_posture_holds_a_mean_up(tmp_path):
    from scripts.posture_table import load_runs
    from src.experiments.summary import posture_table

    def run(n: int, posture: str, nmse: float | None, trial: int = 0, status: str = "finished",
            condition: str = "nominal", series: str = "ours") -> dict:
        return {"series": series, "n_modules": n, "posture": posture, "trial": trial, "status": status,
                "condition": condition, "final_nmse": nmse}

    runs = [run(1, "twisted", 0.04), run(1, "backward", 0.2), run(1, "backward", 0.4, trial=1),
            run(5, "twisted", 0.3), run(5, "backward", None, status="failed"),
            run(5, "twisted", 0.9, condition="dim"), run(1, "twisted", 0.5, series="paper")]
    lines = posture_table(runs, ["ours", "paper"])
    assert lines[0] == "| series | N | twisted | backward |"
    # trials average, a failed posture says so, another condition and another series stay out of the row
    assert lines[2:] == ["| ours | 1 | 0.04 | 0.30 |", "| ours | 5 | 0.30 | failed |", "| paper | 1 | 0.50 | – |"]
    with pytest.raises(FileNotFoundError, match="evaluate@structural"):
        load_runs(tmp_path / "structural")
    for k, r in enumerate(runs):
        (tmp_path / "structural" / "runs" / f"r{k}").mkdir(parents=True)
        (tmp_path / "structural" / "runs" / f"r{k}" / "summary.json").write_text(json.dumps(r))
    with pytest.raises(FileNotFoundError, match="no metrics.json"):
        load_runs(tmp_path / "structural")
    (tmp_path / "structural" / "metrics.json").write_text("{}")
    assert posture_table(load_runs(tmp_path / "structural"), ["ours", "paper"]) == lines


def test_match_modules_pairs_each_true_module_with_its_own_detection():
    from scripts.target_detections import match_modules

    truth = [np.zeros((10, 10), bool) for _ in range(3)]
    truth[0][0:3], truth[1][4:7], truth[2][8:10] = True, True, True
    half = np.zeros((10, 10), bool)
    half[4:7, :5] = True  # half of module 1
    both = truth[0] | truth[1]  # a proposal over modules 0 and 1
    # detections in another order than the modules; module 2 has none
    ious = match_modules(np.array([half, truth[0], both]), truth)
    assert ious == [1.0, 0.5, 0.0]  # module 0 takes its exact match, module 1 the half, nothing is used twice
    assert match_modules(np.zeros((0, 10, 10), bool), truth) == [0.0, 0.0, 0.0]
