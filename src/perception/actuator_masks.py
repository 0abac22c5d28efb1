"""Actuator masks: segmenter candidates of one patch → a fixed (3, S, S) L/C/R mask and found-flags.

The paper's procedure: drop candidates under the score and area thresholds, keep the three
highest-scoring, order them by centroid x → channels left, center, right. Two additions that only
act when the paper's procedure would be ill-defined: a candidate that mostly repeats a
higher-scoring one (the same muscle proposed under two classes) is dropped before the top three are
taken, and when fewer than three remain each goes to the channel of its predicted class (falling back
to its x position), with the other channels flagged missing for the reconstructor to fill.
"""

from __future__ import annotations

import numpy as np

from src.core.labels import MUSCLES


def _dedupe(masks: np.ndarray, order: np.ndarray, overlap: float) -> list[int]:
    kept: list[int] = []
    for i in order:
        area_i = masks[i].sum()
        if all((masks[i] & masks[j]).sum() <= overlap * min(area_i, masks[j].sum()) for j in kept):
            kept.append(int(i))
    return kept


def order_masks(probs: np.ndarray, scores: np.ndarray, labels: np.ndarray, score_thresh: float = 0.5,
                min_area_px: int = 20, overlap: float = 0.6) -> tuple[np.ndarray, np.ndarray]:
    """(3, S, S) bool masks in L/C/R order and (3,) bool found-flags from one patch's candidates.

    probs: (K, S, S) mask probabilities (or binary masks); scores: (K,); labels: (K,) 1-based classes
    in MUSCLES order.
    """
    probs = np.asarray(probs)
    size = probs.shape[-2:]
    out = np.zeros((3,) + size, bool)
    found = np.zeros(3, bool)
    if len(probs) == 0:
        return out, found
    masks = probs > 0.5
    area = masks.reshape(len(masks), -1).sum(1)
    ok = np.nonzero((np.asarray(scores) >= score_thresh) & (area >= min_area_px))[0]
    order = ok[np.argsort(-np.asarray(scores)[ok], kind="stable")]
    kept = _dedupe(masks, order, overlap)[:3]
    cx = [np.nonzero(masks[i])[1].mean() for i in kept]
    if len(kept) == 3:
        for channel, i in enumerate(np.array(kept)[np.argsort(cx, kind="stable")]):
            out[channel], found[channel] = masks[i], True
        return out, found
    for i, x in zip(kept, cx, strict=True):  # fewer than three: trust the class, then the position
        channel = int(labels[i]) - 1
        if not 0 <= channel < 3 or found[channel]:
            channel = min(2, int(3 * x / size[1]))
        if not found[channel]:
            out[channel], found[channel] = masks[i], True
    return out, found


def channel_names(found: np.ndarray) -> list[str]:
    """Names of the channels flagged missing, for log messages."""
    return [MUSCLES[c] for c in range(3) if not found[c]]
