"""LabelMe annotations written from the sim's ground truth, in the format the LabelMe tool saves.

People annotate the hardware rig's images with LabelMe; the sim writes the same files from its
label maps, so the conversion stage cannot tell the two apart.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from src.core import labels as L
from src.core.labels import MUSCLES

LABELME_VERSION = "5.4.1"
MIN_COMPONENT_PX = 4


def mask_polygons(mask: np.ndarray, epsilon_px: float = 0.7) -> list[list[list[float]]]:
    """Outer contours of a binary mask's components, simplified, as LabelMe point lists."""
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    polys = []
    for c in contours:
        if cv2.contourArea(c) < MIN_COMPONENT_PX:
            continue
        c = cv2.approxPolyDP(c, epsilon_px, True)
        if len(c) >= 3:
            polys.append([[float(x), float(y)] for x, y in c[:, 0, :]])
    return polys


def hull_polygon(mask: np.ndarray) -> list[list[float]] | None:
    """The outline a person draws around a module: the convex hull of its muscles."""
    pts = cv2.findNonZero(mask.astype(np.uint8))
    if pts is None or len(pts) < MIN_COMPONENT_PX:
        return None
    hull = cv2.convexHull(pts)[:, 0, :]
    return [[float(x), float(y)] for x, y in hull] if len(hull) >= 3 else None


def _shape(label: str, points: list, group_id: int | None) -> dict:
    return {"label": label, "points": points, "group_id": group_id, "description": "",
            "shape_type": "polygon", "flags": {}, "mask": None}


def shapes_from_labels(labels: np.ndarray, modules: bool = True, muscles: bool = True) -> list[dict]:
    """LabelMe shapes: one 'module' polygon per visible module and 'left'/'center'/'right' polygons
    for its muscles, tied to their module by group_id = module number from the top (1..N)."""
    shapes = []
    present = L.modules_present(labels)
    if modules:
        for m in present:
            poly = hull_polygon(L.module_mask(labels, m))
            if poly:
                shapes.append(_shape("module", poly, m + 1))
    if muscles:
        for m in present:
            for c, name in enumerate(MUSCLES):
                for poly in mask_polygons(L.muscle_mask(labels, m, c)):
                    shapes.append(_shape(name, poly, m + 1))
    return shapes


def labelme_document(image_path: str | Path, height: int, width: int, shapes: list[dict]) -> dict:
    return {"version": LABELME_VERSION, "flags": {}, "shapes": shapes,
            "imagePath": Path(image_path).name, "imageData": None,
            "imageHeight": int(height), "imageWidth": int(width)}
