"""The chain prior: the robot's modules form one connected chain, module n + 1 starting where module n ends.

When the module count is known (a control run) and the detector's confident proposals fall short of it, a weak
proposal is taken only where the chain says a module must be: touching a module already found, and neither a
copy of one nor a part of one (or of two, across their plate). A tip module turned away from the camera scores
low, but it hangs where the chain above it ends; a stray proposal on the cloth does not.
"""

from __future__ import annotations

import numpy as np

from src.perception.extractor import covered_share

DUPLICATE_IOU = 0.3  # a proposal overlapping a found module this much is that module proposed again
INSIDE_FRAC = 0.6  # or lying this much inside one: a part of it (as suppress_contained)


def box_gap(a: np.ndarray, b: np.ndarray) -> float:
    """The distance between two (x0, y0, x1, y1) boxes along the axis they are furthest apart on (0: they touch)."""
    dx = max(a[0] - b[2], b[0] - a[2], 0.0)
    dy = max(a[1] - b[3], b[1] - a[3], 0.0)
    return float(max(dx, dy))


def _overlap(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(IoU, share of `a` inside `b`)."""
    inter = np.prod(np.clip(np.minimum(a[2:], b[2:]) - np.maximum(a[:2], b[:2]), 0, None))
    area_a = max((a[2] - a[0]) * (a[3] - a[1]), 1e-9)
    area_b = max((b[2] - b[0]) * (b[3] - b[1]), 1e-9)
    return float(inter / (area_a + area_b - inter)), float(inter / area_a)


def _repeats(box: np.ndarray, found: np.ndarray) -> bool:
    """Whether `box` is the found module proposed again: a copy of it or a part of it."""
    iou, inside = _overlap(box, found)
    return iou > DUPLICATE_IOU or inside > INSIDE_FRAC


def complete_chain(found: np.ndarray, candidates: np.ndarray, scores: np.ndarray, count: int,
                   reach_frac: float = 0.3) -> list[int]:
    """Indices of `candidates` (boxes, their `scores`) that complete the chain of `found` boxes towards `count`
    modules, best first: each touches the chain (a gap of at most `reach_frac` × the found modules' median box
    height) as it stands when taken, so a second missing module may hang from the first."""
    chain = [np.asarray(b, float) for b in np.asarray(found, float).reshape(-1, 4)]
    if not chain:
        return []
    reach = reach_frac * float(np.median([b[3] - b[1] for b in chain]))
    taken: list[int] = []
    for _ in range(count - len(chain)):
        best = None
        for i in np.argsort(-np.asarray(scores, float), kind="stable"):
            box = np.asarray(candidates[i], float)
            if i in taken or any(_repeats(box, c) for c in chain) or covered_share(box, np.array(chain)) > INSIDE_FRAC:
                continue
            if min(box_gap(box, c) for c in chain) <= reach:
                best = int(i)
                break
        if best is None:
            break
        taken.append(best)
        chain.append(np.asarray(candidates[best], float))
    return taken
