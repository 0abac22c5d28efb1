"""Module frames: the patch coordinates a module's masks are drawn in for the voltage predictor.

    box        the paper's: the extractor's square window around the module's box, scaled to it. A
               module that shortens or tilts is rescaled and shifted with its box, so the patch hides
               part of what the voltages did (notably the common mode: the shortening).
    canonical  ours: a fixed-scale window hung from the module's base. Module 1 hangs from the rig's
               mount, level unless the mount's edge shows the camera rolled (`mount_roll`); module
               n > 1 from the plate it shares with module n − 1, whose line is
               fitted to the band of module n's mask that borders module n − 1. The patch is rotated
               so that base is level and the base point sits at a fixed place, so every module looks
               like the single modules of the training grid, whatever the bends above it did. Masks are
               cut to the module's own (dilated) instance mask, so neighbours never show.

Both frames are computed from the module segmenter's instance masks (learned) or the label map
(oracle), the same way for training data, current and target images. In the canonical frame the
actuator segmenter runs on the canonical RGB patch itself: every module reaches it upright and
alone, as the single modules it was shown, however bent the chain above it is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from src.perception.extractor import background_color

FRAME_KINDS = ("box", "canonical")
CANONICAL_SIZES = ("window_frac", "base_y", "band_frac", "keep_dilate_frac")
# The mount is level in the rig; a mount edge tilted less than this in the image is taken as level, so a camera
# that did not move cuts exactly the training frames (the fit's own error on level mounts is far below it).
MOUNT_MIN_ROLL_DEG = 2.0
MOUNT_MAX_ROLL_DEG = 45.0  # beyond this the blob is not the mount's edge (a cable, a post): taken as level
# long side / short side of the mount's blob for its edge to give a roll; the sim's mount, top and dark front face
# together, reads about 2 : 1 (97 × 42–49 px), and a learned mask that misses a muscle lets the front face in
MOUNT_MIN_ELONGATION = 1.5


@dataclass(frozen=True)
class FrameConfig:
    """How a module's patch is cut: `box` (the paper's, nothing to set) or `canonical`, whose sizes come from
    params.yaml `mask_dataset_ours.frame` and travel in every checkpoint trained on them."""

    kind: str = "box"
    window_frac: float | None = None  # canonical window side, fraction of the image height (the fixed scale)
    base_y: float | None = None  # where the base point sits, fraction of the patch side from the top
    band_frac: float | None = None  # thickness of the mask band the base line is fitted to, fraction of the window
    keep_dilate_frac: float | None = None  # the own-instance mask is grown by this (fraction of the patch side)
    plate_dark_frac: float = 0.3  # plate pixels: darker than this fraction of the background's brightness
    image_height: int | None = None  # height of the images the frame was defined on (set by the mask dataset)

    def __post_init__(self) -> None:
        if self.kind not in FRAME_KINDS:
            raise ValueError(f"frame.kind must be one of {FRAME_KINDS}, got {self.kind!r}")
        unset = [k for k in CANONICAL_SIZES if getattr(self, k) is None]
        if self.kind == "canonical" and unset:
            raise ValueError(f"frame: a canonical frame needs {', '.join(unset)} (params.yaml mask_dataset_ours.frame)")

    @classmethod
    def from_dict(cls, d: dict | None) -> FrameConfig:
        d = dict(d or {})
        unknown = set(d) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"frame: unknown keys {sorted(unknown)} (expected {sorted(cls.__dataclass_fields__)})")
        return cls(**d)

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def principal_angle(ys: np.ndarray, xs: np.ndarray, weights: np.ndarray | None = None) -> float:
    """Angle (radians, in (−π/2, π/2]) of the major axis of a (weighted) pixel set, from the image x axis
    (y down)."""
    w = np.ones(len(xs)) if weights is None else np.asarray(weights, float)
    w = w / w.sum()
    x, y = xs - (w * xs).sum(), ys - (w * ys).sum()
    return 0.5 * math.atan2(2 * (w * x * y).sum(), (w * x * x).sum() - (w * y * y).sum())


def _disk(radius: float) -> np.ndarray:
    r = max(1, int(round(radius)))
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


def _window(mask: np.ndarray, margin: int) -> tuple[slice | None, slice | None]:
    """Row and column slices of `mask`'s bounding box grown by `margin` px, clipped to the image; (None, None)
    if the mask is empty. Morphology within that distance of the mask gives the same pixels as on the whole
    image."""
    ys, xs = np.nonzero(mask)
    if len(ys) == 0:
        return None, None
    return (slice(max(0, ys.min() - margin), min(mask.shape[0], ys.max() + margin + 1)),
            slice(max(0, xs.min() - margin), min(mask.shape[1], xs.max() + margin + 1)))


def plate_angle(gray: np.ndarray, upper: np.ndarray, lower: np.ndarray, reach_px: float, dark: float) -> float | None:
    """Angle of the dark plate between two neighbouring module masks: a darkness-weighted line fit to the
    pixels within `reach_px` of both. None when too few dark pixels are there."""
    disk = _disk(reach_px)
    # the junction lies within reach of `lower`; upper pixels farther than twice that cannot reach it
    rows, cols = _window(lower, 2 * (disk.shape[0] // 2) + 1)
    if rows is None:
        return None
    junction = (cv2.dilate(upper[rows, cols].astype(np.uint8), disk)
                & cv2.dilate(lower[rows, cols].astype(np.uint8), disk))
    ys, xs = np.nonzero(junction)
    ys, xs = ys + rows.start, xs + cols.start
    w = np.clip(dark - gray[ys, xs], 0, None)
    if (w > 0).sum() < 20:
        return None
    keep = w > 0
    return principal_angle(ys[keep], xs[keep], w[keep])


def mount_roll(image: np.ndarray, top_mask: np.ndarray, top_band: np.ndarray, reach_px: float,
               threshold: float = 40.0, grey_spread: float = 30.0) -> float | None:
    """Camera roll (radians) read off the rig's mount: the long side of the grey non-background blob that touches
    the top module's topmost pixels (`top_band`, a bool mask) from outside, within `reach_px` of them (the mount
    is a wide box, level in the rig). None when no elongated blob is there (a rig whose mount is out of view or
    not a box: taken as level)."""
    # everything below happens within reach of the band: work in that window only; the margin covers the
    # 3-px grown mask
    rows, cols = _window(top_band, int(math.ceil(reach_px)) + 4)
    if rows is None:
        return None
    pixels = image[rows, cols].astype(np.float32)
    diff = np.abs(pixels - background_color(image).astype(np.float32)).max(-1) > threshold
    # the mount is grey and the muscles are coloured: a learned mask that misses part of module 1 (a 30° roll
    # it never saw) leaves muscle pixels that would join the mount's blob
    diff &= pixels.max(-1) - pixels.min(-1) < grey_spread
    band = top_band[rows, cols].astype(np.uint8)
    outside = ~cv2.dilate(top_mask[rows, cols].astype(np.uint8), _disk(3)).astype(bool)
    # within reach of the band: a distance transform, as a dilation by a window-sized disk costs more than
    # the rest of the frame fit
    region = (cv2.distanceTransform(1 - band, cv2.DIST_L2, cv2.DIST_MASK_PRECISE) <= reach_px) & outside
    _, comp = cv2.connectedComponents((diff & region).astype(np.uint8), connectivity=8)
    touching = comp[cv2.dilate(band, _disk(8)).astype(bool) & (comp > 0)]
    if len(touching) == 0:
        return None
    ys, xs = np.nonzero(comp == np.bincount(touching).argmax())
    ys, xs = ys + rows.start, xs + cols.start
    if len(xs) < 50:
        return None
    # the long side of the blob's smallest enclosing rectangle: the muscles' tops notch the mount's lower edge,
    # which would tilt a principal axis, not the hull
    corners = cv2.boxPoints(cv2.minAreaRect(np.stack([xs, ys], 1).astype(np.float32)))
    sides = [corners[1] - corners[0], corners[2] - corners[1]]
    long_side, short_side = sorted(sides, key=lambda v: -float(np.hypot(*v)))
    if np.hypot(*long_side) < MOUNT_MIN_ELONGATION * np.hypot(*short_side):  # no edge to read a roll from
        return None
    angle = math.atan2(float(long_side[1]), float(long_side[0]))
    return (angle + math.pi / 2) % math.pi - math.pi / 2


def module_bases(module_masks: np.ndarray, band_px: float, image: np.ndarray | None = None,
                 plate_dark_frac: float = 0.3) -> tuple[np.ndarray, np.ndarray]:
    """Base point (N, 2) (x, y) and base angle (N,) in radians of each module, masks top to bottom.

    Module 1: the top band of its mask, level (the mount is fixed to the rig) unless `image` shows the mount
    rolled by `MOUNT_MIN_ROLL_DEG` or more (the camera turned about its axis): then at the mount's angle, the
    band measured across it. Module n > 1: the band of its mask within `band_px` of module n − 1's nearest
    pixel; its angle is the plate line's, fitted to the dark plate pixels between the two masks when `image`
    is given (a learned mask's boundary is too smooth to follow a tilted plate), else to the band itself.
    Without a usable band: the top band, level.
    """
    points = np.zeros((len(module_masks), 2))
    angles = np.zeros(len(module_masks))
    gray = dark = None
    if image is not None:
        gray = image.astype(np.float32).mean(-1)
        dark = plate_dark_frac * float(np.median(background_color(image)))
    for i, mask in enumerate(module_masks):
        ys, xs = np.nonzero(mask)
        if len(xs) == 0:
            continue
        band = None
        if i == 0 and gray is not None:
            top = np.zeros_like(mask, bool)
            top[ys, xs] = ys <= ys.min() + band_px
            roll = mount_roll(image, mask, top, 20 * band_px)  # 20 bands: a window's side, the whole mount
            if roll is not None and MOUNT_MIN_ROLL_DEG <= abs(math.degrees(roll)) <= MOUNT_MAX_ROLL_DEG:
                depth = ys * math.cos(roll) - xs * math.sin(roll)  # distance along the rolled module axis
                band, angles[i] = depth <= depth.min() + band_px, roll
        elif i > 0 and module_masks[i - 1].any():
            dist = cv2.distanceTransform((~module_masks[i - 1]).astype(np.uint8), cv2.DIST_L2, 3)[ys, xs]
            near = dist <= dist.min() + band_px
            if near.sum() >= 5:
                band = near
                fitted = None if gray is None else plate_angle(gray, module_masks[i - 1], mask, 2 * band_px, dark)
                angles[i] = principal_angle(ys[near], xs[near]) if fitted is None else fitted
        if band is None:
            band = ys <= ys.min() + band_px
        points[i] = xs[band].mean(), ys[band].mean()
    return points, angles


def canonical_matrix(point: np.ndarray, angle: float, window_px: float, size: int, base_y: float) -> np.ndarray:
    """2×3 affine: image → patch, rotating by −angle about `point`, which lands at (size/2, base_y·size)."""
    s = size / window_px
    c, sn = math.cos(angle), math.sin(angle)
    rot = s * np.array([[c, sn], [-sn, c]])
    offset = np.array([size / 2.0, base_y * size]) - rot @ np.asarray(point, float)
    return np.hstack([rot, offset[:, None]])


def canonical_matrices(module_masks: np.ndarray, cfg: FrameConfig, size: int,
                       image: np.ndarray | None = None) -> np.ndarray:
    """(N, 2, 3) image → canonical patch affines for modules ordered top to bottom (`image`: fit the plates)."""
    height = module_masks.shape[1]
    if cfg.image_height is not None and height != cfg.image_height:
        raise ValueError(f"canonical frame was defined on {cfg.image_height}-px-high images, this one is {height} px "
                         "high: the fixed scale would not match (retrain on this camera)")
    window_px = cfg.window_frac * height
    points, angles = module_bases(module_masks, cfg.band_frac * window_px, image, cfg.plate_dark_frac)
    return np.stack([canonical_matrix(p, a, window_px, size, cfg.base_y) for p, a in zip(points, angles, strict=True)])


def keep_masks(module_masks: np.ndarray, mats: np.ndarray, cfg: FrameConfig, size: int) -> np.ndarray:
    """(N, S, S) bool: each module's own instance mask in its patch, grown by `keep_dilate_frac`."""
    kernel = _disk(cfg.keep_dilate_frac * size)
    return np.stack([cv2.dilate(cv2.warpAffine(m.astype(np.uint8), a, (size, size), flags=cv2.INTER_NEAREST,
                                               borderMode=cv2.BORDER_CONSTANT, borderValue=0), kernel) > 0
                     for m, a in zip(module_masks, mats, strict=True)]).reshape(len(mats), size, size)


def canonical_patches(image: np.ndarray, mats: np.ndarray, keep: np.ndarray, background: np.ndarray) -> np.ndarray:
    """(N, S, S, 3) uint8: the image cut with each module's canonical affine, everything outside the module's
    own (grown) mask blended into the background colour, so neighbours never show."""
    size = keep.shape[-1]
    bg = tuple(float(c) for c in background)
    out = np.empty((len(mats), size, size, 3), np.uint8)
    for i, a in enumerate(mats):
        crop = cv2.warpAffine(image, a, (size, size), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                              borderValue=bg)
        alpha = cv2.GaussianBlur(keep[i].astype(np.float32), (5, 5), 0)[..., None]  # a soft edge, no hard seam
        out[i] = np.clip(alpha * crop + (1 - alpha) * np.asarray(background, float), 0, 255).round().astype(np.uint8)
    return out


def warp_maps(maps: np.ndarray, module_masks: np.ndarray, cfg: FrameConfig, size: int,
              image: np.ndarray | None = None) -> np.ndarray:
    """Cut an image-sized label map (H, W) into each module's canonical patch, nearest neighbour: (N, S, S)."""
    mats = canonical_matrices(module_masks, cfg, size, image)
    return np.stack([cv2.warpAffine(maps.astype(np.uint8), m, (size, size), flags=cv2.INTER_NEAREST,
                                    borderMode=cv2.BORDER_CONSTANT, borderValue=0) for m in mats])


def silhouettes(module_masks: np.ndarray, cfg: FrameConfig, size: int, image: np.ndarray | None = None
                ) -> np.ndarray:
    """(N, 1, S, S) bool: each module's own instance mask in its canonical patch (a second view's channel)."""
    if len(module_masks) == 0:
        return np.zeros((0, 1, size, size), bool)
    mats = canonical_matrices(module_masks, cfg, size, image)
    return np.stack([cv2.warpAffine(m.astype(np.uint8), a, (size, size), flags=cv2.INTER_NEAREST,
                                    borderMode=cv2.BORDER_CONSTANT, borderValue=0) > 0
                     for m, a in zip(module_masks, mats, strict=True)])[:, None]
