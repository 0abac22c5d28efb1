"""LabelMe JSON → COCO instance segmentation, validated and deterministic.

Shapes: `polygon` (≥ 3 points), `rectangle` (2 corner points), `circle` (2 points: the center and a
point on the circle; written as a polygon of the circle's area) and `mask` (LabelMe's AI mask: 2
points, the top-left and bottom-right pixels of a box, and a base64 PNG bitmap of that box; written
as the pixel-edge outlines of its regions, holes filled). Other shape types (line, linestrip, point,
...) are an error unless their label is ignored. Shapes with the same label and `group_id` in one
image are one instance (a muscle split in two by an occluder is still one muscle); shapes without a
`group_id` are instances of their own. Labels must be in `labels` (they become the categories, in
that order) or in `ignore`; anything else is an error. Points are clipped to the image; every
segmentation is a list of polygons.

All inputs are validated before anything is written: the JSON type of every field read (of every
shape, ignored labels included), then each converted shape's geometry. An error is one line that
names the file, the shape (index and label) and the field or problem, and leaves no output behind.
Same input → identical bytes.
"""

from __future__ import annotations

import base64
import binascii
import io
import json
import math
import os
from collections import defaultdict
from pathlib import Path

import cv2
import numpy as np
from PIL import Image
from pycocotools import mask as mask_utils

from src.data import atomic

SHAPE_TYPES = ("polygon", "rectangle", "circle", "mask")


class LabelMeError(ValueError):
    """A LabelMe file that cannot be converted; the message names the file and the problem."""


_JSON_TYPES = {bool: "boolean", int: "integer", float: "number", str: "string", list: "array", dict: "object"}


def _show(value: object) -> str:
    """A value as the JSON file spells it, with its JSON type."""
    if value is None:
        return "null"
    text = json.dumps(value)
    if len(text) > 40:  # a mask or a long point list would swamp the one-line message
        text = text[:37] + "..."
    return f"{text} ({_JSON_TYPES.get(type(value), type(value).__name__)})"


def _bad_field(where: str, obj: dict, field: str, expected: str) -> LabelMeError:
    got = f"got {_show(obj[field])}" if field in obj else "it is missing"
    return LabelMeError(f"{where}: {field} must be {expected}, {got}")


def _check_optional(where: str, obj: dict, fields: tuple[tuple[str, type, str], ...]) -> None:
    """Each (field, type, expected) that is present and not null must be of that type."""
    for field, kind, expected in fields:
        if obj.get(field) is not None and not isinstance(obj[field], kind):
            raise _bad_field(where, obj, field, expected)


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)  # JSON true is not a number


def _is_finite_number(value: object) -> bool:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:  # an integer beyond float range
        return False


def _check_document(path: Path, doc: object) -> None:
    """Types of the file-level fields the converter reads."""
    if not isinstance(doc, dict) or "shapes" not in doc or "imagePath" not in doc:
        raise LabelMeError(f"{path}: not a LabelMe file (needs 'shapes' and 'imagePath')")
    where = str(path)
    if not isinstance(doc["shapes"], list):
        raise _bad_field(where, doc, "shapes", "a list")
    if not isinstance(doc["imagePath"], str) or not doc["imagePath"]:
        raise _bad_field(where, doc, "imagePath", "a non-empty string")
    for field in ("imageWidth", "imageHeight"):
        if not _is_int(doc.get(field)) or doc[field] <= 0:
            raise _bad_field(where, doc, field, "a positive integer")
    _check_optional(where, doc, (("imageData", str, "a base64 string or null"), ("flags", dict, "an object or null")))


def _check_shape(path: Path, index: int, shape: object) -> str:
    """Types of one shape's fields; returns the 'file: shape i (label)' prefix for its messages."""
    if not isinstance(shape, dict):
        raise LabelMeError(f"{path}: shape {index} must be an object with label and points, got {_show(shape)}")
    if not isinstance(shape.get("label"), str):
        raise _bad_field(f"{path}: shape {index}", shape, "label", "a string")
    where = f"{path}: shape {index} ({shape['label']!r})"
    points = shape.get("points")
    if not isinstance(points, list) or not all(isinstance(p, list) and len(p) == 2 for p in points):
        raise _bad_field(where, shape, "points", "a list of [x, y] points")
    for p in points:
        if not all(_is_finite_number(v) for v in p):
            raise LabelMeError(f"{where}: points must hold finite numbers, got the point {_show(p)}")
    if shape.get("group_id") is not None and not _is_int(shape["group_id"]):
        raise _bad_field(where, shape, "group_id", "an integer or null")
    _check_optional(where, shape, (
        ("shape_type", str, "a string or null"),
        ("flags", dict, "an object or null"),
        ("description", str, "a string or null"),
        ("mask", str, "a base64-encoded PNG or null"),
    ))
    return where


def _clip(pts: np.ndarray, width: int, height: int) -> list[float]:
    pts[:, 0] = pts[:, 0].clip(0, width)
    pts[:, 1] = pts[:, 1].clip(0, height)
    return [round(float(v), 2) for v in pts.reshape(-1)]


def _circle_polygon(pts: np.ndarray) -> np.ndarray:
    (cx, cy), (px, py) = pts
    r = math.hypot(px - cx, py - cy)
    # enough vertices that the chords stay within ~0.25 px of the arc (sagitta ≈ r (pi/n)^2 / 2)
    n = min(1024, max(32, math.ceil(math.pi * math.sqrt(2 * r))))
    step = 2 * math.pi / n
    # an inscribed n-gon is smaller than its circle; this radius gives it the circle's area
    radius = r * math.sqrt(step / math.sin(step))
    angles = np.arange(n) * step
    return np.stack([cx + radius * np.cos(angles), cy + radius * np.sin(angles)], axis=1)


def _decode_mask(where: str, shape: dict) -> np.ndarray:
    if shape.get("mask") is None:
        raise _bad_field(where, shape, "mask", "a base64-encoded PNG of the box (a mask shape needs one)")
    try:
        data = base64.b64decode(shape["mask"])
    except (binascii.Error, ValueError) as e:
        raise LabelMeError(f"{where}: mask is not valid base64 ({e})") from None
    try:
        with Image.open(io.BytesIO(data)) as im:
            fmt = im.format
            bitmap = np.asarray(im)
    except (OSError, ValueError, Image.DecompressionBombError):
        raise LabelMeError(f"{where}: mask is not a base64-encoded PNG (its data is not an image)") from None
    if fmt != "PNG":
        raise LabelMeError(f"{where}: mask must be a base64-encoded PNG, got a {fmt} image")
    if bitmap.ndim != 2:
        raise LabelMeError(f"{where}: mask must be a one-channel bitmap, got an image of shape {bitmap.shape}")
    return bitmap != 0


def _bitmap_outlines(bitmap: np.ndarray) -> list[np.ndarray]:
    """Outer outlines of a bitmap's 4-connected regions along pixel edges (pixel (row i, column j)
    covers [j, j+1] x [i, i+1]), as (n, 2) x, y arrays; rasterized they give the bitmap back with
    its holes filled."""
    cells = bitmap.astype(np.uint8)
    # 4-connected, so that regions touching at a corner do not enclose the pixels between them
    n, regions, stats, _ = cv2.connectedComponentsWithStats(cells, connectivity=4)
    outlines = []
    for k in range(1, n):
        x, y, w, h = (int(v) for v in stats[k, :4])
        region = (regions[y:y + h, x:x + w] == k).astype(np.uint8)
        # On a half-pixel grid each pixel is a 3x3 block whose outer samples lie on its edges, so
        # the contour through the samples is the pixel-edge outline (a contour through pixel
        # centers would lose half a pixel all round). A sample of margin keeps it off the border.
        grid = np.zeros((2 * h + 3, 2 * w + 3), np.uint8)
        for dy in range(3):
            for dx in range(3):
                grid[1 + dy:1 + dy + 2 * h:2, 1 + dx:1 + dx + 2 * w:2] |= region
        contours, _ = cv2.findContours(grid, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        outlines += [(c[:, 0, :].astype(float) - 1) / 2 + (x, y) for c in contours]
    return outlines


def _mask_polygons(where: str, shape: dict, pts: np.ndarray, width: int, height: int) -> list[list[float]]:
    if len(pts) != 2:
        raise LabelMeError(f"{where}: a mask needs 2 points (its box's top-left and bottom-right), got {len(pts)}")
    bitmap = _decode_mask(where, shape)
    (x0, y0), (x1, y1) = pts.min(0), pts.max(0)
    # the points are the box's first and last pixel, so the box is one pixel wider than x1 - x0
    box_w, box_h = x1 - x0 + 1, y1 - y0 + 1
    h, w = bitmap.shape
    if abs(box_w - w) >= 0.5 or abs(box_h - h) >= 0.5:
        raise LabelMeError(f"{where}: mask is a {w}x{h} bitmap but its points [[{x0:g}, {y0:g}], [{x1:g}, {y1:g}]] "
                           f"span a {box_w:g}x{box_h:g} box")
    # a dragged mask keeps its bitmap and gets fractional points: place it at the nearest pixel
    ox, oy = round(float(x0)), round(float(y0))
    xs, ys, xe, ye = max(ox, 0), max(oy, 0), min(ox + w, width), min(oy + h, height)
    if xs >= xe or ys >= ye:
        return []  # the box lies outside the image
    outlines = _bitmap_outlines(bitmap[ys - oy:ye - oy, xs - ox:xe - ox])
    return [_clip(o + (xs, ys), width, height) for o in outlines]


def _shape_polygons(where: str, shape: dict, width: int, height: int) -> list[list[float]]:
    """The polygons (flat x, y lists, clipped to the image) of one type-checked shape."""
    kind = shape.get("shape_type") or "polygon"
    pts = np.asarray(shape["points"], dtype=float).reshape(-1, 2)
    if kind == "rectangle":
        if len(pts) != 2:
            raise LabelMeError(f"{where}: a rectangle needs 2 points, got {len(pts)}")
        (x0, y0), (x1, y1) = pts.min(0), pts.max(0)
        pts = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    elif kind == "polygon":
        if len(pts) < 3:
            raise LabelMeError(f"{where}: polygon has {len(pts)} points, needs at least 3")
    elif kind == "circle":
        if len(pts) != 2:
            raise LabelMeError(f"{where}: a circle needs 2 points (its center and a point on it), got {len(pts)}")
        pts = _circle_polygon(pts)
    elif kind == "mask":
        return _mask_polygons(where, shape, pts, width, height)
    else:
        raise LabelMeError(f"{where}: unsupported shape_type {kind!r} (supported: {', '.join(SHAPE_TYPES)})")
    return [_clip(pts, width, height)]


def read_labelme(path: Path, labels: list[str], ignore: list[str]) -> dict:
    """One validated image record: file, size and instances [(label, [polygon, ...])]."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))  # LabelMe writes UTF-8 whatever the locale
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise LabelMeError(f"{path}: unreadable LabelMe JSON ({e})") from None
    _check_document(path, doc)
    # LabelMe on Windows writes imagePath with backslashes
    image_path = (path.parent / doc["imagePath"].replace("\\", "/")).resolve()
    if not image_path.is_file():
        raise LabelMeError(f"{path}: image {doc['imagePath']!r} not found")
    try:
        with Image.open(image_path) as im:
            width, height = im.size
    except (OSError, Image.DecompressionBombError) as e:
        raise LabelMeError(f"{path}: image {doc['imagePath']!r} is not readable ({e})") from None
    declared = (doc["imageWidth"], doc["imageHeight"])
    if declared != (width, height):
        raise LabelMeError(
            f"{path}: imageWidth x imageHeight {declared[0]}x{declared[1]} does not match the image "
            f"{doc['imagePath']!r} ({width}x{height})"
        )
    wheres = [_check_shape(path, i, shape) for i, shape in enumerate(doc["shapes"])]
    groups: dict[tuple, list] = defaultdict(list)
    for i, (where, shape) in enumerate(zip(wheres, doc["shapes"], strict=True)):
        label = shape["label"]
        if label in ignore:
            continue
        if label not in labels:
            raise LabelMeError(f"{path}: shape {i} has unknown label {label!r} (known: {labels}, ignored: {ignore})")
        gid = shape.get("group_id")
        key = (label, gid) if gid is not None else (label, f"shape{i}")
        groups[key].extend(_shape_polygons(where, shape, width, height))
    instances = [(label, polys) for (label, _), polys in groups.items()]
    return {"image_path": image_path, "width": width, "height": height, "instances": instances}


def split_files(files: list[Path], val_fraction: float, seed: int) -> tuple[list[Path], list[Path]]:
    """Seeded split of the sorted file list: same files, same seed → same split."""
    files = sorted(files)
    order = np.random.default_rng(seed).permutation(len(files))
    n_val = int(round(val_fraction * len(files)))
    val = {int(i) for i in order[:n_val]}
    return [f for i, f in enumerate(files) if i not in val], [f for i, f in enumerate(files) if i in val]


def to_coco(records: list[dict], labels: list[str], image_root: Path, out_dir: Path, description: str) -> dict:
    """COCO dict; `info.image_root` is the image folder relative to `out_dir` (portable, no absolute paths)."""
    cat_id = {name: i + 1 for i, name in enumerate(labels)}
    images, annotations = [], []
    for image_id, rec in enumerate(records, start=1):
        images.append({"id": image_id, "file_name": rec["image_path"].relative_to(image_root).as_posix(),
                       "width": rec["width"], "height": rec["height"]})
        for label, polys in rec["instances"]:
            if not polys:
                continue  # a mask whose box lies outside the image
            rle = mask_utils.merge(mask_utils.frPyObjects(polys, rec["height"], rec["width"]))
            area = float(mask_utils.area(rle))
            if area <= 0:
                continue  # a degenerate polygon (all points on a line) covers no pixel
            annotations.append({
                "id": len(annotations) + 1, "image_id": image_id, "category_id": cat_id[label],
                "segmentation": polys, "area": area,
                "bbox": [round(float(v), 2) for v in mask_utils.toBbox(rle)], "iscrowd": 0,
            })
    return {
        "info": {"description": description, "version": "1.0",
                 "image_root": Path(os.path.relpath(image_root, out_dir.resolve())).as_posix()},
        "images": images,
        "annotations": annotations,
        "categories": [{"id": cat_id[n], "name": n, "supercategory": "robot"} for n in labels],
    }


def convert(
    input_dir: str | Path,
    out_dir: str | Path,
    labels: list[str],
    ignore: list[str] = (),
    val_fraction: float = 0.2,
    seed: int = 0,
) -> dict:
    """Convert every LabelMe JSON under `input_dir` to out_dir/{train,val}.json; returns counts."""
    input_dir, out_dir = Path(input_dir), Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    labels, ignore = list(labels), list(ignore)
    if overlap := set(labels) & set(ignore):
        raise ValueError(f"labels and ignore overlap: {sorted(overlap)}")
    files = sorted(p for p in input_dir.rglob("*.json") if p.name != "manifest.json")
    if not files:
        raise LabelMeError(f"{input_dir}: no LabelMe JSON files found")
    root = input_dir.resolve()
    train_files, val_files = split_files(files, val_fraction, seed)
    splits = {}
    for name, split in (("train", train_files), ("val", val_files)):
        records = [read_labelme(f, labels, ignore) for f in split]
        for rec in records:
            if not rec["image_path"].is_relative_to(root):
                raise LabelMeError(f"{rec['image_path']}: image lies outside {input_dir}")
        splits[name] = to_coco(records, labels, root, out_dir, f"{input_dir.as_posix()} ({name})")
    for name, coco in splits.items():  # written only after every file validated
        atomic.write_text(out_dir / f"{name}.json", json.dumps(coco, separators=(",", ":")) + "\n")
    return {name: {"images": len(c["images"]), "annotations": len(c["annotations"])} for name, c in splits.items()}
