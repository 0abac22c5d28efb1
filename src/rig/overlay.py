"""Pictures people look at: label maps in colour."""

from __future__ import annotations

import numpy as np

from src.core import labels as L

_MUSCLE_COLORS = np.array([[230, 60, 60], [60, 180, 75], [60, 110, 230]], np.uint8)  # L, C, R


def label_colors(labels: np.ndarray) -> np.ndarray:
    """RGB rendering of a label map: muscles red/green/blue (L/C/R), darker for lower modules."""
    out = np.full(labels.shape + (3,), 255, np.uint8)
    for m in range(L.MAX_MODULES):
        shade = 1.0 - 0.13 * m
        for c in range(3):
            out[labels == L.muscle_code(m, c)] = (_MUSCLE_COLORS[c] * shade).astype(np.uint8)
        out[labels == L.PLATE + m] = (40, 40, 40)
    out[labels == L.PAYLOAD] = (120, 120, 120)
    out[labels == L.OBSTACLE] = (200, 160, 60)
    out[labels == L.MOUNT] = (150, 150, 150)
    return out
