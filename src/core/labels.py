"""The robot's parts as every layer names them: the muscle order and the ground-truth label-map format.

Label maps: one uint8 image per capture, one code per visible part.

    0                 background (cloth, frame)
    1 + 3*m + c       muscle c (0 left, 1 center, 2 right) of module m (0 = top module)
    PLATE + m         the plate at the bottom of module m
    PAYLOAD, OBSTACLE the tip weight and the obstacle

Left/center/right are the muscles' identities, named as the default front camera sees them at rest;
they are also the voltage channel order.
"""

from __future__ import annotations

import numpy as np

MUSCLES = ("left", "center", "right")  # channel order everywhere: as the camera sees them
MAX_MODULES = 5
PLATE = 32
MOUNT = 62
PAYLOAD = 63
OBSTACLE = 64


def muscle_code(module: int, muscle: int) -> int:
    return 1 + 3 * module + muscle


def muscle_mask(labels: np.ndarray, module: int, muscle: int) -> np.ndarray:
    return labels == muscle_code(module, muscle)


def module_mask(labels: np.ndarray, module: int) -> np.ndarray:
    """A module is its three muscles; the plates are the separators between modules."""
    lo = muscle_code(module, 0)
    return (labels >= lo) & (labels < lo + 3)


def modules_present(labels: np.ndarray) -> list[int]:
    codes = np.unique(labels)
    muscles = codes[(codes >= 1) & (codes < PLATE)]
    return sorted({int((c - 1) // 3) for c in muscles})
