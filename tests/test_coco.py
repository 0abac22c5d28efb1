"""LabelMe → COCO: correct instances, deterministic bytes, and clear errors that write nothing."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from pycocotools.coco import COCO

from src.config import ROOT
from src.data.coco import LabelMeError, convert
from src.stages import labelme_to_coco


def _shape(label, points, group_id=None, shape_type="polygon"):
    return {"label": label, "points": points, "group_id": group_id, "shape_type": shape_type, "flags": {}}


def _write(folder: Path, name: str, shapes: list, size=(40, 30), declared=None) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.zeros((size[1], size[0], 3), np.uint8)).save(folder / f"{name}.png")
    w, h = declared or size
    doc = {"version": "5.4.1", "flags": {}, "shapes": shapes, "imagePath": f"{name}.png",
           "imageData": None, "imageWidth": w, "imageHeight": h}
    path = folder / f"{name}.json"
    path.write_text(json.dumps(doc))
    return path


def _good_set(folder: Path) -> None:
    for i in range(5):
        _write(folder, f"img{i}", [
            _shape("module", [[2, 2], [20, 2], [20, 10], [2, 10]], 1),
            _shape("module", [[2, 12], [20, 12], [20, 20]], 2),
            _shape("left", [[1, 1], [5, 1], [5, 5]], 1),  # muscle polygons are ignored here
        ])
    # a module split in two by an occluder (same group id) and a rectangle without a group id
    _write(folder, "split", [
        _shape("module", [[0, 0], [10, 0], [10, 10], [0, 10]], 3),
        _shape("module", [[20, 0], [30, 0], [30, 10], [20, 10]], 3),
        _shape("module", [[5, 25], [35, 15]], None, "rectangle"),
    ])


def test_converts_polygons_rectangles_and_groups(tmp_path):
    _good_set(tmp_path / "in")
    counts = convert(tmp_path / "in", tmp_path / "out", ["module"], ["left", "center", "right"], 0.34, 0)
    assert counts["train"]["images"] + counts["val"]["images"] == 6
    assert counts["val"]["images"] == 2
    annotations = {}
    for split in ("train", "val"):
        coco = COCO(str(tmp_path / "out" / f"{split}.json"))
        assert [c["name"] for c in coco.loadCats(coco.getCatIds())] == ["module"]
        for img in coco.loadImgs(coco.getImgIds()):
            assert (tmp_path / "in" / img["file_name"]).exists()
            annotations[img["file_name"]] = coco.loadAnns(coco.getAnnIds(imgIds=img["id"]))
            for ann in annotations[img["file_name"]]:
                assert coco.annToMask(ann).sum() > 0
    split = annotations["split.png"]
    assert len(split) == 2
    grouped = next(a for a in split if len(a["segmentation"]) == 2)
    assert grouped["bbox"] == [0.0, 0.0, 30.0, 10.0] and abs(grouped["area"] - 200) < 25
    rect = next(a for a in split if len(a["segmentation"]) == 1)
    assert rect["bbox"] == [5.0, 15.0, 30.0, 10.0]
    assert all(len(annotations[f"img{i}.png"]) == 2 for i in range(5))
    info = json.loads((tmp_path / "out" / "train.json").read_text())["info"]
    assert info["image_root"] == "../in"


def test_output_is_deterministic(tmp_path):
    _good_set(tmp_path / "in")
    for out in ("a", "b"):
        convert(tmp_path / "in", tmp_path / out, ["module"], ["left"], 0.34, 0)
    for split in ("train", "val"):
        assert (tmp_path / "a" / f"{split}.json").read_bytes() == (tmp_path / "b" / f"{split}.json").read_bytes()
    convert(tmp_path / "in", tmp_path / "c", ["module"], ["left"], 0.34, 1)
    assert (tmp_path / "a" / "val.json").read_bytes() != (tmp_path / "c" / "val.json").read_bytes()


def _break(folder: Path, case: str) -> tuple[Path, str]:
    if case == "unreadable":
        bad = folder / "bad.json"
        bad.write_text("{not json")
        return bad, "unreadable LabelMe JSON"
    if case == "missing_image":
        bad = _write(folder, "bad", [_shape("module", [[0, 0], [5, 0], [5, 5]], 1)])
        (folder / "bad.png").unlink()
        return bad, "image 'bad.png' not found"
    if case == "unknown_label":
        return _write(folder, "bad", [_shape("tentacle", [[0, 0], [5, 0], [5, 5]], 1)]), "unknown label 'tentacle'"
    if case == "two_points":
        return _write(folder, "bad", [_shape("module", [[0, 0], [5, 0]], 1)]), "polygon has 2 points"
    if case == "size_mismatch":
        return (_write(folder, "bad", [_shape("module", [[0, 0], [5, 0], [5, 5]])], declared=(64, 48)),
                "64x48 does not match the image 'bad.png' (40x30)")
    if case == "line":
        return (_write(folder, "bad", [_shape("module", [[0, 0], [5, 0]], 1, "line")]),
                "shape 0 ('module'): unsupported shape_type 'line'")
    raise AssertionError(case)


@pytest.mark.parametrize(
    "case", ["unreadable", "missing_image", "unknown_label", "two_points", "size_mismatch", "line"]
)
def test_bad_input_names_file_and_problem_and_writes_nothing(tmp_path, case, capsys):
    _good_set(tmp_path / "in")
    bad, message = _break(tmp_path / "in", case)
    with pytest.raises(LabelMeError) as err:
        convert(tmp_path / "in", tmp_path / "out", ["module"], ["left"], 0.34, 0)
    assert str(bad) in str(err.value) and message in str(err.value)
    assert not (tmp_path / "out" / "train.json").exists() and not (tmp_path / "out" / "val.json").exists()
    # the stage reports the same error and fails
    code = labelme_to_coco.main(["--dataset", "coco_modules", "--input", str(tmp_path / "in"),
                                 "--out", str(tmp_path / "out2"), "--params", str(ROOT / "params.yaml")])
    assert code == 1 and message in capsys.readouterr().err
