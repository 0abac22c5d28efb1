"""LabelMe 5 files as the tool writes them: circle and mask shapes convert, everything else is a
one-line error naming the file, the shape and the field."""

from __future__ import annotations

import base64
import io
import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import Image
from pycocotools.coco import COCO

from src.config import ROOT
from src.data.coco import LabelMeError, convert
from src.stages import labelme_to_coco

W, H = 64, 48


def _shape(label, points, shape_type="polygon", group_id=None, mask=None):
    # every key LabelMe 5 writes for a shape
    return {"label": label, "points": points, "group_id": group_id, "description": "",
            "shape_type": shape_type, "flags": {}, "mask": mask}


def _png_b64(bitmap: np.ndarray) -> str:
    # LabelMe 5 saves the bool bitmap through PIL (a mode "1" PNG) and base64-encodes it
    buf = io.BytesIO()
    Image.fromarray(bitmap).save(buf, format="PNG")
    return base64.b64encode(buf.getvalue()).decode()


def _mask_shape(label, bitmap, x0, y0, group_id=None):
    h, w = bitmap.shape
    return _shape(label, [[x0, y0], [x0 + w - 1, y0 + h - 1]], "mask", group_id, _png_b64(bitmap))


def _doc(name: str, shapes: list) -> dict:
    return {"version": "5.4.1", "flags": {}, "shapes": shapes, "imagePath": f"{name}.png",
            "imageData": None, "imageHeight": H, "imageWidth": W}


def _write(folder: Path, name: str, doc: dict, image_name: str | None = None) -> Path:
    image = folder / (image_name or f"{name}.png")
    for d in (folder, image.parent):
        d.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.zeros((H, W, 3), np.uint8)).save(image)
    path = folder / f"{name}.json"
    path.write_text(json.dumps(doc))
    return path


def _convert_one(tmp_path: Path, shapes: list, out: str = "out") -> tuple[COCO, list[dict]]:
    _write(tmp_path / "in", "img", _doc("img", shapes))
    convert(tmp_path / "in", tmp_path / out, ["module"], ["left"], 1.0, 0)
    coco = COCO(str(tmp_path / out / "val.json"))
    return coco, coco.loadAnns(coco.getAnnIds())


def _blob() -> np.ndarray:
    """A 17x23 bitmap: an ellipse with a notch, and a separate speck (two regions, one shape)."""
    bitmap = np.zeros((17, 23), np.uint8)
    cv2.ellipse(bitmap, (10, 8), (9, 6), 20, 0, 360, 1, -1)
    bitmap[:9, 9:12] = 0  # from the top edge in, so that the notch is no hole
    bitmap[14:16, 20:22] = 1
    return bitmap.astype(bool)


def test_circles_convert_to_polygons_of_their_area_clipped_to_the_image(tmp_path):
    coco, anns = _convert_one(tmp_path, [
        _shape("module", [[20, 24], [30, 24]], "circle"),       # r = 10, inside the image
        _shape("module", [[60, 10], [60, 18]], "circle"),       # r = 8, its right side outside
        _shape("module", [[40, 30], [45, 30]], "circle", 7),    # r = 5 and a polygon: one instance
        _shape("module", [[50, 40], [60, 40], [60, 46]], "polygon", 7),
        _shape("left", [[5, 5], [9, 5]], "circle"),             # ignored label
    ])
    assert len(anns) == 3
    inside, clipped, grouped = sorted(anns, key=lambda a: a["id"])
    assert abs(inside["area"] - math.pi * 100) < 0.02 * math.pi * 100
    assert np.allclose(inside["bbox"], [10, 14, 20, 20], atol=1)
    assert len(inside["segmentation"]) == 1 and len(inside["segmentation"][0]) >= 64  # >= 32 vertices
    x, y, w, h = clipped["bbox"]
    assert x + w <= W and np.allclose([x, y, h], [52, 2, 16], atol=1)
    mask = coco.annToMask(clipped).astype(bool)
    yy, xx = np.mgrid[:H, :W]
    disk = (xx + 0.5 - 60) ** 2 + (yy + 0.5 - 10) ** 2 <= 64  # the part of the circle in the image
    assert (mask & disk).sum() / (mask | disk).sum() > 0.95
    assert len(grouped["segmentation"]) == 2


def test_masks_convert_pixel_exact(tmp_path):
    blob = _blob()
    coco, anns = _convert_one(tmp_path, [
        _mask_shape("module", blob, 5, 7),
        _mask_shape("module", blob, 50, 40, group_id=2),   # runs off the right and bottom edges
        _shape("module", [[0, 0], [4, 0], [4, 4], [0, 4]], "polygon", 2),  # same instance
    ])
    assert len(anns) == 2
    whole, grouped = sorted(anns, key=lambda a: a["id"])
    expected = np.zeros((H, W), bool)
    expected[7:24, 5:28] = blob
    assert (coco.annToMask(whole).astype(bool) == expected).all()
    assert whole["area"] == blob.sum()
    ys, xs = np.nonzero(blob)
    assert whole["bbox"] == [5.0 + xs.min(), 7.0 + ys.min(), xs.max() - xs.min() + 1.0, ys.max() - ys.min() + 1.0]
    assert len(whole["segmentation"]) == 2  # the ellipse and the speck
    expected = np.zeros((H, W), bool)
    expected[40:, 50:] = blob[:H - 40, :W - 50]
    expected[:4, :4] = True
    assert (coco.annToMask(grouped).astype(bool) == expected).all()


def test_mask_holes_are_filled(tmp_path):
    ring = np.zeros((21, 21), np.uint8)
    cv2.circle(ring, (10, 10), 9, 1, -1)
    cv2.circle(ring, (10, 10), 4, 0, -1)
    coco, [ann] = _convert_one(tmp_path, [_mask_shape("module", ring.astype(bool), 3, 4)])
    disk = np.zeros((21, 21), np.uint8)
    cv2.circle(disk, (10, 10), 9, 1, -1)
    assert (coco.annToMask(ann)[4:25, 3:24] == disk).all() and ann["area"] == disk.sum()


def test_dragged_and_grey_masks_are_placed_at_the_nearest_pixel(tmp_path):
    blob = _blob()
    dragged = _mask_shape("module", blob, 10.4, 20.6)  # a mask moved in LabelMe: same bitmap, fractional box
    grey = _mask_shape("module", blob, 30, 2)
    grey["mask"] = _png_b64(blob.astype(np.uint8) * 255)  # a mode "L" PNG works too
    outside = _mask_shape("module", blob, 70, 2)  # wholly outside the image: no instance
    coco, anns = _convert_one(tmp_path, [dragged, grey, outside])
    assert len(anns) == 2
    first, second = sorted(anns, key=lambda a: a["id"])
    expected = np.zeros((H, W), bool)
    expected[21:38, 10:33] = blob
    assert (coco.annToMask(first).astype(bool) == expected).all()
    assert second["area"] == blob.sum()


def test_new_shapes_convert_to_identical_bytes(tmp_path):
    shapes = [_shape("module", [[20, 24], [31.3, 27.7]], "circle"), _mask_shape("module", _blob(), 5, 7)]
    _convert_one(tmp_path, shapes, "a")
    _convert_one(tmp_path, shapes, "b")
    assert (tmp_path / "a" / "val.json").read_bytes() == (tmp_path / "b" / "val.json").read_bytes()


def test_windows_image_path_resolves(tmp_path):
    doc = _doc("img", [_shape("module", [[2, 2], [20, 2], [20, 10]])])
    doc["imagePath"] = "..\\images\\img.png"  # LabelMe on Windows
    _write(tmp_path / "in" / "ann", "img", doc, image_name="../images/img.png")
    counts = convert(tmp_path / "in", tmp_path / "out", ["module"], [], 1.0, 0)
    assert counts["val"] == {"images": 1, "annotations": 1}
    assert json.loads((tmp_path / "out" / "val.json").read_text())["images"][0]["file_name"] == "images/img.png"


def _convert_error(tmp_path: Path, doc: dict) -> tuple[Path, str]:
    """The bad file and the converter's error for a set of one good and one bad file; nothing is written."""
    _write(tmp_path / "in", "good", _doc("good", [_shape("module", [[2, 2], [20, 2], [20, 10]])]))
    bad = _write(tmp_path / "in", "bad", doc)
    with pytest.raises(LabelMeError) as err:
        convert(tmp_path / "in", tmp_path / "out", ["module"], ["left", "center", "right"], 0.5, 0)
    assert not (tmp_path / "out" / "train.json").exists() and not (tmp_path / "out" / "val.json").exists()
    return bad, str(err.value)


def _stage_error(tmp_path: Path, capsys) -> str:
    code = labelme_to_coco.main(["--dataset", "coco_modules", "--input", str(tmp_path / "in"),
                                 "--out", str(tmp_path / "out2"), "--params", str(ROOT / "params.yaml")])
    assert code == 1
    return capsys.readouterr().err


@pytest.mark.parametrize("shape_type", ["line", "linestrip", "point", "points", "ellipse", "Polygon"])
def test_unsupported_shape_type_names_the_file_and_the_shape(tmp_path, shape_type, capsys):
    doc = _doc("bad", [_shape("module", [[1, 1], [5, 5], [9, 1]]), _shape("module", [[1, 1], [5, 5]], shape_type)])
    bad, message = _convert_error(tmp_path, doc)
    assert message.startswith(f"{bad}: shape 1 ('module'): unsupported shape_type {shape_type!r}")
    assert message in _stage_error(tmp_path, capsys)


def test_unsupported_shape_type_with_an_ignored_label_is_skipped(tmp_path):
    _, anns = _convert_one(tmp_path, [_shape("left", [[1, 1], [5, 5]], "line"),
                                      _shape("module", [[1, 1], [5, 5]], "circle")])
    assert len(anns) == 1


def _bad_png(kind: str) -> str:
    buf = io.BytesIO()
    if kind == "jpeg":
        Image.fromarray(np.zeros((3, 4), np.uint8)).save(buf, format="JPEG")
    else:  # a colour PNG, not a bitmap
        Image.fromarray(np.zeros((3, 4, 3), np.uint8)).save(buf, format="PNG")
    return base64.b64encode(buf.getvalue()).decode()


_POLY = [[1, 1], [9, 1], [9, 9]]
_MASK = np.ones((3, 4), bool)
# (case, how to break a good file, the field the message must name, shape index or None)
MALFORMED = [
    ("shapes_dict", lambda d: d.update(shapes={"label": "module"}), "shapes", None),
    ("imagePath_int", lambda d: d.update(imagePath=5), "imagePath", None),
    ("imagePath_empty", lambda d: d.update(imagePath=""), "imagePath", None),
    ("imageWidth_str", lambda d: d.update(imageWidth=str(W)), "imageWidth", None),
    ("imageWidth_bool", lambda d: d.update(imageWidth=True), "imageWidth", None),
    ("imageHeight_float", lambda d: d.update(imageHeight=float(H)), "imageHeight", None),
    ("imageHeight_missing", lambda d: d.pop("imageHeight"), "imageHeight", None),
    ("imageData_int", lambda d: d.update(imageData=5), "imageData", None),
    ("flags_list", lambda d: d.update(flags=[]), "flags", None),
    ("shape_not_object", lambda d: d["shapes"].append(["module", _POLY]), "shape 3", None),
    ("label_int", lambda d: d["shapes"][1].update(label=5), "label", 1),
    ("label_missing", lambda d: d["shapes"][1].pop("label"), "label", 1),
    ("points_str", lambda d: d["shapes"][1].update(points="1,1 9,1 9,9"), "points", 1),
    ("points_missing", lambda d: d["shapes"][1].pop("points"), "points", 1),
    ("points_triples", lambda d: d["shapes"][1].update(points=[[1, 1, 0], [9, 1, 0], [9, 9, 0]]), "points", 1),
    ("points_flat", lambda d: d["shapes"][1].update(points=[1, 1, 9, 1, 9, 9]), "points", 1),
    ("points_str_number", lambda d: d["shapes"][1].update(points=[[1, "1"], [9, 1], [9, 9]]), "points", 1),
    ("points_bool", lambda d: d["shapes"][1].update(points=[[True, 1], [9, 1], [9, 9]]), "points", 1),
    ("points_nan", lambda d: d["shapes"][1].update(points=[[math.nan, 1], [9, 1], [9, 9]]), "points", 1),
    ("points_huge_int", lambda d: d["shapes"][1].update(points=[[10**400, 1], [9, 1], [9, 9]]), "points", 1),
    ("group_id_str", lambda d: d["shapes"][1].update(group_id="3"), "group_id", 1),
    ("group_id_float", lambda d: d["shapes"][1].update(group_id=3.5), "group_id", 1),
    ("group_id_bool", lambda d: d["shapes"][1].update(group_id=True), "group_id", 1),
    ("group_id_list", lambda d: d["shapes"][1].update(group_id=[3]), "group_id", 1),
    ("shape_type_int", lambda d: d["shapes"][1].update(shape_type=1), "shape_type", 1),
    ("shape_flags_str", lambda d: d["shapes"][1].update(flags="x"), "flags", 1),
    ("description_int", lambda d: d["shapes"][1].update(description=5), "description", 1),
    ("ignored_group_id_str", lambda d: d["shapes"][1].update(label="left", group_id="3"), "group_id", 1),
    ("circle_3_points", lambda d: d["shapes"][1].update(shape_type="circle"), "points", 1),
    ("mask_int", lambda d: d["shapes"][2].update(mask=5), "mask", 2),
    ("mask_missing", lambda d: d["shapes"][2].update(mask=None), "mask", 2),
    ("mask_not_base64", lambda d: d["shapes"][2].update(mask="not base64!"), "mask", 2),
    ("mask_not_image", lambda d: d["shapes"][2].update(mask=base64.b64encode(b"no image").decode()), "mask", 2),
    ("mask_jpeg", lambda d: d["shapes"][2].update(mask=_bad_png("jpeg")), "mask", 2),
    ("mask_colour", lambda d: d["shapes"][2].update(mask=_bad_png("colour")), "mask", 2),
    ("mask_box_too_big", lambda d: d["shapes"][2].update(points=[[10, 10], [20, 20]]), "mask", 2),
    ("mask_box_one_short", lambda d: d["shapes"][2].update(points=[[10, 10], [12, 11]]), "mask", 2),
    ("mask_one_point", lambda d: d["shapes"][2].update(points=[[10, 10]]), "points", 2),
]


@pytest.mark.parametrize("case,breaks,field,index", MALFORMED, ids=[m[0] for m in MALFORMED])
def test_malformed_field_is_one_line_naming_file_shape_and_field(tmp_path, capsys, case, breaks, field, index):
    doc = _doc("bad", [_shape("module", _POLY), _shape("module", _POLY, group_id=1),
                       _mask_shape("module", _MASK, 10, 10)])
    breaks(doc)
    bad, message = _convert_error(tmp_path, doc)
    assert message.startswith(f"{bad}: ") and field in message and "\n" not in message
    if index is not None:
        label = doc["shapes"][index].get("label")
        assert f"shape {index} ({label!r})" in message if isinstance(label, str) else f"shape {index}" in message
    assert "Traceback" not in (err := _stage_error(tmp_path, capsys)) and err.count("\n") == 1
    assert message in err
