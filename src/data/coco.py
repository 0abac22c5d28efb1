"""LabelMe JSON → COCO instance segmentation, validated and deterministic.

Shapes: `polygon` (≥ 3 points) and `rectangle` (2 corner points). Shapes with the same label and
`group_id` in one image are one instance (a muscle split in two by an occluder is still one muscle);
shapes without a `group_id` are instances of their own. Labels must be in `labels` (they become the
categories, in that order) or in `ignore`; anything else is an error. Points are clipped to the image.

All inputs are validated before anything is written; an error names the file and the problem, and
leaves no output behind. Same input → identical bytes.
"""

from __future__ import annotations

import json
import os
from collections import defaultdict
from pathlib import Path

import numpy as np
from PIL import Image
from pycocotools import mask as mask_utils

from src.data import atomic


class LabelMeError(ValueError):
    """A LabelMe file that cannot be converted; the message names the file and the problem."""


def _polygon_points(path: Path, index: int, shape: dict, width: int, height: int) -> list[float]:
    kind = shape.get("shape_type") or "polygon"
    try:
        pts = np.asarray(shape.get("points"), dtype=float)
    except (TypeError, ValueError):
        raise LabelMeError(f"{path}: shape {index} ({shape.get('label')!r}): points are not numbers") from None
    if pts.ndim != 2 or pts.shape[1:] != (2,):
        raise LabelMeError(f"{path}: shape {index} ({shape.get('label')!r}): points must be [[x, y], ...]")
    if kind == "rectangle":
        if len(pts) != 2:
            raise LabelMeError(f"{path}: shape {index}: a rectangle needs 2 points, got {len(pts)}")
        (x0, y0), (x1, y1) = pts.min(0), pts.max(0)
        pts = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    elif kind == "polygon":
        if len(pts) < 3:
            raise LabelMeError(
                f"{path}: shape {index} ({shape.get('label')!r}): polygon has {len(pts)} points, needs at least 3"
            )
    else:
        raise LabelMeError(f"{path}: shape {index}: unsupported shape_type {kind!r} (polygon or rectangle)")
    if not np.isfinite(pts).all():
        raise LabelMeError(f"{path}: shape {index}: non-finite point coordinates")
    pts[:, 0] = pts[:, 0].clip(0, width)
    pts[:, 1] = pts[:, 1].clip(0, height)
    return [round(float(v), 2) for v in pts.reshape(-1)]


def read_labelme(path: Path, labels: list[str], ignore: list[str]) -> dict:
    """One validated image record: file, size and instances [(label, [polygon, ...])]."""
    try:
        doc = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise LabelMeError(f"{path}: unreadable LabelMe JSON ({e})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("shapes"), list) or not doc.get("imagePath"):
        raise LabelMeError(f"{path}: not a LabelMe file (needs 'shapes' and 'imagePath')")
    image_path = (path.parent / doc["imagePath"]).resolve()
    if not image_path.is_file():
        raise LabelMeError(f"{path}: image {doc['imagePath']!r} not found")
    try:
        with Image.open(image_path) as im:
            width, height = im.size
    except OSError as e:
        raise LabelMeError(f"{path}: image {doc['imagePath']!r} is not readable ({e})") from None
    declared = (doc.get("imageWidth"), doc.get("imageHeight"))
    if declared != (width, height):
        raise LabelMeError(
            f"{path}: imageWidth x imageHeight {declared[0]}x{declared[1]} does not match the image "
            f"{doc['imagePath']!r} ({width}x{height})"
        )
    groups: dict[tuple, list] = defaultdict(list)
    for i, shape in enumerate(doc["shapes"]):
        label = shape.get("label")
        if label in ignore:
            continue
        if label not in labels:
            raise LabelMeError(f"{path}: shape {i} has unknown label {label!r} (known: {labels}, ignored: {ignore})")
        gid = shape.get("group_id")
        key = (label, gid) if gid is not None else (label, f"shape{i}")
        groups[key].append(_polygon_points(path, i, shape, width, height))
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
