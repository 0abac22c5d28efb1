"""Pose coverage: how far a plan's chains turn, in depth and in the image plane, and what the training set misses."""

from __future__ import annotations

import numpy as np

from src.data.capture import hard_pose_plan, pose_plan
from src.data.coverage import coverage_summary, module_turns


def test_the_muscle_behind_turns_the_tip_in_depth_and_the_front_ones_sideways(clean_cfg):
    plans = [(2, np.zeros((2, 3))), (2, [[0, 5, 0]] * 2), (2, [[5, 0, 0]] * 2), (2, [[0, 0, 5]] * 2)]
    rest, center, left, right = module_turns(clean_cfg, plans)
    assert np.abs(rest).max() < 0.5  # hanging straight
    assert abs(center[1, 0]) > 20 and abs(center[1, 1]) < 2  # the center muscle sits behind the module
    assert abs(center[1, 0]) > 1.5 * abs(center[0, 0])  # the tip turns furthest: the bends add up
    # the left and right muscles sit at the front corners: opposite turns in the image plane, alike in depth
    assert left[1, 1] * right[1, 1] < 0 and abs(left[1, 1]) > 20 and np.isclose(left[1, 0], right[1, 0], atol=1)
    assert center[1, 0] * left[1, 0] < 0  # behind pulls the tip away from the camera, the front corners toward it


def test_the_summary_counts_the_tips_that_turn_further_than_any_training_tip(clean_cfg):
    training = pose_plan(4, [3], 5.0, 0)
    hard = hard_pose_plan(4, [3], 5.0, 3)
    turns = {name: module_turns(clean_cfg, [(s.n_modules, s.volts) for s in plan])
             for name, plan in (("train", training), ("hard", hard))}
    summary = coverage_summary(turns, "train")
    assert summary["train"]["3"]["chains"] == 4 and "beyond_training_depth" not in summary["train"]["3"]
    deepest = max(abs(t[-1, 0]) for t in turns["train"])
    beyond = np.mean([abs(t[-1, 0]) > deepest for t in turns["hard"]])
    assert summary["hard"]["3"]["beyond_training_depth"] == round(float(beyond), 3)
    assert summary["hard"]["3"]["tip_depth_deg"]["max"] >= summary["hard"]["3"]["tip_depth_deg"]["p90"]
