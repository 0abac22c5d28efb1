"""Module extractor: module boxes → ordered, background-blended, fixed-size patches.

Boxes are sorted by centre y (top to bottom = module index, the correspondence between current and
target images). Each box is grown by a margin into a square window (so the patch keeps the module's
aspect ratio), cut out with one affine warp (windows may cross the image border: the background
fills in), and its border is blended smoothly into the background colour so the patch edge carries
no clutter. Label maps are cut with the same warp (nearest neighbour), which is how ground truth and
the oracle get patches in exactly the same frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class PatchConfig:
    """How a module box becomes a patch; the values live in conf/perception_chain.yaml and in each checkpoint."""

    size: int  # patch side, px
    margin: float  # window = longest box side × (1 + 2·margin)
    feather: float  # width of the blend ramp, fraction of the patch side

    @classmethod
    def from_dict(cls, d: dict) -> PatchConfig:
        return cls(size=int(d["size"]), margin=float(d["margin"]), feather=float(d["feather"]))

    def as_dict(self) -> dict:
        return {"size": self.size, "margin": self.margin, "feather": self.feather}


def sort_top_to_bottom(boxes: np.ndarray) -> np.ndarray:
    """Indices that order (x0, y0, x1, y1) boxes by centre y, top first."""
    boxes = np.asarray(boxes, float).reshape(-1, 4)
    return np.argsort((boxes[:, 1] + boxes[:, 3]) / 2.0, kind="stable")


def covered_share(box: np.ndarray, others: np.ndarray) -> float:
    """The share of `box` (x0, y0, x1, y1) that the union of the `others` boxes covers, on the pixel grid."""
    x0, y0 = np.floor(box[:2]).astype(int)
    x1, y1 = np.maximum(np.ceil(box[2:]).astype(int), (x0 + 1, y0 + 1))
    covered = np.zeros((y1 - y0, x1 - x0), bool)
    for ox0, oy0, ox1, oy1 in np.asarray(others, float).reshape(-1, 4):
        covered[max(int(round(oy0)) - y0, 0):max(int(round(oy1)) - y0, 0),
                max(int(round(ox0)) - x0, 0):max(int(round(ox1)) - x0, 0)] = True
    return float(covered.mean())


def suppress_contained(boxes: np.ndarray, scores: np.ndarray, max_inside: float = 0.6) -> np.ndarray:
    """Indices of boxes to keep, best first: a box lying mostly inside the better-scoring ones kept is a part of
    a module proposed again, or the halves of two neighbours proposed as one across their plate (modules in a
    chain overlap only at their plates)."""
    boxes = np.asarray(boxes, float).reshape(-1, 4)
    kept: list[int] = []
    for i in np.argsort(-np.asarray(scores), kind="stable"):
        if not kept or covered_share(boxes[i], boxes[kept]) <= max_inside:
            kept.append(int(i))
    return np.array(kept, int)


def square_windows(boxes: np.ndarray, margin: float) -> np.ndarray:
    """(N, 3) windows (x0, y0, side): squares centred on the boxes, side = longest side × (1 + 2·margin)."""
    boxes = np.asarray(boxes, float).reshape(-1, 4)
    cx, cy = (boxes[:, 0] + boxes[:, 2]) / 2, (boxes[:, 1] + boxes[:, 3]) / 2
    side = np.maximum(boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]) * (1 + 2 * margin)
    side = np.maximum(side, 4.0)
    return np.stack([cx - side / 2, cy - side / 2, side], axis=1)


def window_matrix(window: np.ndarray, size: int) -> np.ndarray:
    """The 2×3 affine taking image pixels of `window` onto a size×size patch."""
    x0, y0, side = window
    s = size / side
    return np.array([[s, 0, -x0 * s], [0, s, -y0 * s]], np.float64)


def background_color(image: np.ndarray, border: int = 4) -> np.ndarray:
    """Median colour of the image's outer frame: the cloth, whatever the lighting."""
    frame = np.concatenate([image[:border].reshape(-1, 3), image[-border:].reshape(-1, 3),
                            image[:, :border].reshape(-1, 3), image[:, -border:].reshape(-1, 3)])
    return np.median(frame, axis=0)


def feather_alpha(size: int, feather: float) -> np.ndarray:
    """(size, size) weights: 1 in the middle, a cosine ramp to 0 at the edges."""
    ramp_px = max(1.0, feather * size)
    d = np.minimum(np.arange(size) + 0.5, size - 0.5 - np.arange(size))
    ramp = 0.5 - 0.5 * np.cos(np.pi * np.clip(d / ramp_px, 0, 1))
    return np.minimum.outer(ramp, ramp).astype(np.float32)


def extract_patches(image: np.ndarray, boxes: np.ndarray, cfg: PatchConfig,
                    background: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Patches (N, S, S, 3) uint8 and windows (N, 3) for boxes already in module order."""
    bg = background_color(image) if background is None else np.asarray(background, float)
    windows = square_windows(boxes, cfg.margin)
    alpha = feather_alpha(cfg.size, cfg.feather)[..., None]
    patches = np.empty((len(windows), cfg.size, cfg.size, 3), np.uint8)
    for i, w in enumerate(windows):
        crop = cv2.warpAffine(image, window_matrix(w, cfg.size), (cfg.size, cfg.size), flags=cv2.INTER_AREA,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=tuple(float(c) for c in bg))
        patches[i] = np.clip(alpha * crop + (1 - alpha) * bg, 0, 255).round().astype(np.uint8)
    return patches, windows


def crop_maps(maps: np.ndarray, windows: np.ndarray, size: int) -> np.ndarray:
    """Cut a label map (H, W) or a stack of masks (K, H, W) with the patches' windows, nearest neighbour.

    Returns (N, size, size) for a label map, (N, K, size, size) for a mask stack.
    """
    stack = maps[None] if maps.ndim == 2 else maps
    out = np.zeros((len(windows), len(stack), size, size), np.uint8)
    for i, w in enumerate(windows):
        m = window_matrix(w, size)
        for k, layer in enumerate(stack):
            out[i, k] = cv2.warpAffine(layer.astype(np.uint8), m, (size, size), flags=cv2.INTER_NEAREST,
                                       borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return out[:, 0] if maps.ndim == 2 else out


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(len(a), len(b)) IoU of (x0, y0, x1, y1) boxes."""
    a, b = np.asarray(a, float).reshape(-1, 4), np.asarray(b, float).reshape(-1, 4)
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.clip(rb - lt, 0, None).prod(-1)
    area = lambda x: (x[:, 2] - x[:, 0]) * (x[:, 3] - x[:, 1])  # noqa: E731
    return inter / np.maximum(area(a)[:, None] + area(b)[None] - inter, 1e-9)


def mask_box(mask: np.ndarray) -> np.ndarray | None:
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return None
    return np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], float)
