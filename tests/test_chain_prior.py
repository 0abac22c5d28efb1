"""The chain prior: with the module count known, a weak proposal fills a gap only where the chain goes on."""

from __future__ import annotations

import numpy as np

from src.perception.chain import box_gap, complete_chain

# a 3-module chain hanging down the image, 60 px per module; the tip module (y 220-260) is foreshortened
FOUND = np.array([[100, 100, 160, 160], [102, 160, 162, 220]], float)
TIP = [104, 221, 160, 258]
STRAY = [400, 50, 460, 110]  # a proposal on the cloth, away from the robot
PART = [105, 105, 150, 150]  # a part of the top module proposed again
COPY = [101, 162, 161, 219]  # the second module proposed again


def test_a_weak_tip_touching_the_chain_fills_the_count_and_a_stray_one_does_not():
    candidates = np.array([STRAY, PART, COPY, TIP], float)
    scores = np.array([0.4, 0.35, 0.3, 0.14])
    assert complete_chain(FOUND, candidates, scores, count=3) == [3]
    assert complete_chain(FOUND, candidates[:3], scores[:3], count=3) == []  # nothing that continues the chain
    assert complete_chain(FOUND, candidates, scores, count=2) == []  # the count is met already


def test_a_proposal_across_the_plate_of_two_found_modules_is_not_a_missing_module():
    across = [101, 135, 161, 185]  # the lower part of module 1 and the upper part of 2, neither a copy nor a part
    candidates = np.array([across, TIP], float)
    assert complete_chain(FOUND, candidates, np.array([0.6, 0.14]), count=3) == [1]


def test_two_missing_modules_hang_one_from_the_other():
    below_tip = [106, 259, 158, 290]
    candidates = np.array([below_tip, TIP], float)  # the lower one alone touches nothing found
    assert complete_chain(FOUND, candidates, np.array([0.2, 0.1]), count=4) == [1, 0]
    assert complete_chain(FOUND[:0], candidates, np.array([0.2, 0.1]), count=4) == []  # no chain to extend


def test_box_gap_is_zero_for_touching_boxes():
    assert box_gap(np.array(FOUND[0]), np.array(FOUND[1])) == 0.0
    assert box_gap(np.array(FOUND[1]), np.array(TIP, float)) == 1.0
    assert box_gap(np.array(FOUND[0]), np.array(STRAY, float)) == 240.0
