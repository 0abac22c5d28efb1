"""Module extractor, actuator-mask ordering, oracle perception and the segmenter round trip."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from src.core import labels as L
from src.perception.actuator_masks import order_masks
from src.perception.extractor import (
    PatchConfig,
    background_color,
    crop_maps,
    extract_patches,
    sort_top_to_bottom,
    square_windows,
)
from src.perception.pipeline import OraclePerception
from src.rig.sim import SimRig


def test_boxes_sort_top_to_bottom_by_centre_y():
    boxes = np.array([[0, 200, 10, 260], [0, 10, 10, 90], [0, 95, 10, 190], [0, 0, 10, 400]])
    # centres y: 230, 50, 142.5, 200
    assert sort_top_to_bottom(boxes).tolist() == [1, 2, 3, 0]


def test_windows_are_squares_around_the_box():
    w = square_windows(np.array([[100, 50, 140, 150]]), margin=0.1)[0]
    assert np.allclose(w, [120 - 60, 100 - 60, 120])


def _scene() -> tuple[np.ndarray, np.ndarray]:
    image = np.full((200, 160, 3), 150, np.uint8)
    image[60:120, 70:90] = (200, 80, 40)  # the "module"
    image[0:10, 0:10] = (0, 0, 0)  # clutter near the corner, outside the window
    labels = np.zeros((200, 160), np.uint8)
    labels[60:120, 70:90] = L.muscle_code(0, 1)
    return image, labels


def test_patches_keep_the_module_and_blend_the_border_into_the_background():
    image, labels = _scene()
    cfg = PatchConfig(size=64, margin=0.2, feather=0.15)
    patches, windows = extract_patches(image, np.array([[70, 60, 90, 120]]), cfg)
    p = patches[0].astype(int)
    assert patches.shape == (1, 64, 64, 3)
    assert np.abs(p[32, 32] - [200, 80, 40]).max() <= 2  # module centre untouched
    bg = background_color(image)
    for edge in (p[0], p[-1], p[:, 0], p[:, -1]):
        assert np.abs(edge - bg).max() <= 2  # border is pure background
    # the label map cut with the same window lands on the same pixels
    lab = crop_maps(labels, windows, 64)[0]
    module_px = lab == L.muscle_code(0, 1)
    assert module_px.any() and (np.abs(p[module_px] - [200, 80, 40]).max(1) <= 60).mean() > 0.9
    stack = crop_maps(np.stack([labels > 0, labels == 0]), windows, 64)
    assert stack.shape == (1, 2, 64, 64) and np.array_equal(stack[0, 0].astype(bool), module_px)


def test_window_crossing_the_image_border_fills_with_background():
    image, _ = _scene()
    patches, _ = extract_patches(image, np.array([[150, 180, 170, 230]]), PatchConfig(32, 0.1, 0.1))
    assert np.abs(patches[0].astype(int) - background_color(image)).max() <= 2


def _bar(x0: int, size: int = 40) -> np.ndarray:
    m = np.zeros((size, size), np.float32)
    m[5:35, x0:x0 + 6] = 0.9
    return m


def test_top3_by_score_then_centroid_x_order():
    masks = np.stack([_bar(30), _bar(4), _bar(17), _bar(10)])
    scores = np.array([0.9, 0.8, 0.95, 0.6])
    labels = np.array([1, 1, 1, 1])  # class labels do not matter when three are found
    out, found = order_masks(masks, scores, labels)
    assert found.all()
    assert [np.nonzero(out[c])[1].min() for c in range(3)] == [4, 17, 30]  # the 0.6 one is dropped


def test_score_area_and_duplicate_filters_and_missing_channel_flag():
    tiny = np.zeros((40, 40), np.float32)
    tiny[0:2, 0:2] = 1.0
    dup = _bar(17)
    masks = np.stack([_bar(4), _bar(17), dup, tiny, _bar(30)])
    scores = np.array([0.9, 0.95, 0.94, 0.99, 0.3])  # right muscle below threshold
    labels = np.array([1, 2, 1, 3, 3])  # the duplicate of "center" was also proposed as "left"
    out, found = order_masks(masks, scores, labels, score_thresh=0.5, min_area_px=20)
    assert found.tolist() == [True, True, False]
    assert np.nonzero(out[0])[1].min() == 4 and np.nonzero(out[1])[1].min() == 17 and not out[2].any()


def test_fewer_than_three_masks_use_their_class_then_position():
    out, found = order_masks(np.stack([_bar(30), _bar(4)]), np.array([0.9, 0.9]), np.array([3, 3]))
    # both claim "right": the higher-scoring first one keeps it, the other falls back to its x third
    assert found.tolist() == [True, False, True]
    assert out[2].any() and np.nonzero(out[0])[1].min() == 4
    none, nothing = order_masks(np.zeros((0, 40, 40)), np.zeros(0), np.zeros(0))
    assert none.shape == (3, 40, 40) and not nothing.any()


def test_oracle_perception_matches_ground_truth(clean_cfg):
    with SimRig(clean_cfg, 3) as rig:
        frame = rig.step(np.tile([3.0, 0.0, 1.0], (3, 1)))
    obs = OraclePerception(PatchConfig(96, 0.15, 0.12)).observe(frame.image, frame.labels)
    assert obs.n_modules == 3 and obs.found.all()
    assert obs.masks.shape == (3, 3, 96, 96)
    cy = (obs.boxes[:, 1] + obs.boxes[:, 3]) / 2
    assert np.all(np.diff(cy) > 0)
    for i in range(3):  # L/C/R masks ordered left to right in every patch
        xs = [np.nonzero(obs.masks[i, c])[1].mean() for c in range(3)]
        assert xs[0] < xs[1] < xs[2]
    with pytest.raises(ValueError, match="ground-truth"):
        OraclePerception(PatchConfig(96, 0.15, 0.12)).observe(frame.image, None)


@pytest.fixture(scope="module")
def tiny_coco(tmp_path_factory, clean_cfg):
    """A handful of real sim captures → LabelMe → COCO."""
    from src.data.capture import capture_set, pose_plan
    from src.data.coco import convert

    root = tmp_path_factory.mktemp("seg")
    rigs: dict[int, SimRig] = {}
    plan = pose_plan(2, [1, 2], 5.0, 3)
    capture_set(plan, root / "poses", lambda n: rigs.setdefault(n, SimRig(clean_cfg, n)), "h", annotate=True)
    convert(root / "poses", root / "coco", ["module"], ["left", "center", "right"], 0.5, 0)
    return root


def _seg_cfg(**kw) -> dict:
    cfg = {"arch": "resnet18_fpn_slim", "classes": ["module"], "min_size": 128, "max_size": 160,
           "anchor_sizes": [16, 32, 64, 128, 256], "anchor_ratios": [0.5, 1.0, 2.0], "max_detections": 10,
           "score_thresh": 0.5, "iterations": 4, "warmup": 1, "batch_size": 2, "lr": 1e-3,
           "checkpoint_every": 2, "seed": 0, "image_mean": None}
    return cfg | kw


def test_segmenter_train_evaluate_predict_round_trip(tiny_coco, tmp_path):
    from src.perception.segmenter import load_segmenter
    from src.perception.train import evaluate_coco, predict, train_segmenter

    out = tmp_path / "seg.pt"
    result = train_segmenter(_seg_cfg(), tiny_coco / "coco" / "train.json", out)
    assert len(result["history"]) == 4 and all(np.isfinite(r["loss"]) for r in result["history"])
    ckpt = torch.load(out, weights_only=True)
    assert ckpt["config"]["classes"] == ["module"] and len(ckpt["config"]["image_mean"]) == 3
    model, cfg = load_segmenter(out)
    assert cfg["min_size"] == 128 and not model.training
    assert model.transform.image_mean == cfg["image_mean"]  # normalization travels with the weights
    metrics = evaluate_coco(out, tiny_coco / "coco" / "val.json")
    assert set(metrics) >= {"segm_AP", "segm_AP50", "bbox_AP50"} and metrics["images"] == 2
    from src.data.atomic import read_png

    image = read_png(tiny_coco / "poses" / "pose_n2_000.png")
    det = predict(model, [image])[0]
    assert det["masks"].shape[1:] == (640, 480) and len(det["boxes"]) == len(det["scores"])
    # loaded channels-last for speed; the detections are the plain layout's
    assert model.backbone.body.conv1.weight.is_contiguous(memory_format=torch.channels_last)
    plain = predict(model.to(memory_format=torch.contiguous_format), [image])[0]
    assert len(plain["scores"]) == len(det["scores"])
    np.testing.assert_allclose(np.sort(plain["scores"]), np.sort(det["scores"]), atol=1e-4)


def test_a_segmenter_runs_its_backbone_in_bf16_where_its_config_says_so(tiny_coco, tmp_path, monkeypatch):
    from src.data.atomic import read_png
    from src.perception.segmenter import load_segmenter, save_segmenter
    from src.perception.train import predict, train_segmenter

    out = tmp_path / "seg.pt"
    train_segmenter(_seg_cfg(), tiny_coco / "coco" / "train.json", out)
    model, cfg = load_segmenter(out)
    save_segmenter(out, model, cfg | {"inference_precision": "bf16"})  # the same weights, run in bf16
    image = read_png(tiny_coco / "poses" / "pose_n2_000.png")
    monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: True)  # the bf16 path on any CPU
    bf16, _ = load_segmenter(out)
    inner = []
    bf16.backbone.body.conv1.register_forward_hook(lambda m, a, y: inner.append(y.dtype))
    features = bf16.backbone(torch.rand(1, 3, 64, 64))
    assert inner == [torch.bfloat16] and all(f.dtype == torch.float32 for f in features.values())  # heads get fp32
    assert not torch.is_autocast_enabled("cpu")  # the hook left autocast
    det = predict(bf16, [image])[0]
    assert det["boxes"].dtype == np.float32 and det["masks"].shape[1:] == (640, 480)
    monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: False)
    fallback, _ = load_segmenter(out)
    assert not fallback.backbone._forward_hooks  # no native bf16: the backbone runs in fp32


def test_segmenter_training_resumes_from_its_checkpoint(tiny_coco, tmp_path):
    from src.perception.train import train_segmenter

    out, resume = tmp_path / "seg.pt", tmp_path / "resume" / "seg.pt"

    def die_after_three(step: int, record: dict) -> None:
        if step == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train_segmenter(_seg_cfg(), tiny_coco / "coco" / "train.json", out, resume, on_step=die_after_three)
    assert resume.exists() and not out.exists()
    result = train_segmenter(_seg_cfg(), tiny_coco / "coco" / "train.json", out, resume)
    assert result["resumed_from"] == 2 and [r["step"] for r in result["history"]] == [1, 2, 3, 4]
    assert out.exists() and not resume.exists()
    # a changed config does not resume from stale state
    with pytest.raises(KeyboardInterrupt):
        train_segmenter(_seg_cfg(), tiny_coco / "coco" / "train.json", out, resume, on_step=die_after_three)
    fresh = train_segmenter(_seg_cfg(lr=5e-4), tiny_coco / "coco" / "train.json", out, resume)
    assert fresh["resumed_from"] == 0


def test_a_box_inside_a_better_one_is_suppressed_but_chain_neighbours_are_kept():
    from src.perception.extractor import suppress_contained

    boxes = np.array([[200, 60, 260, 150], [205, 95, 265, 140], [200, 145, 262, 235]])
    scores = np.array([0.99, 0.6, 0.97])
    assert sorted(suppress_contained(boxes, scores).tolist()) == [0, 2]


def test_a_box_across_the_plate_of_two_better_ones_is_suppressed():
    from src.perception.extractor import covered_share, suppress_contained

    # a hard N = 5 chain bent sideways (held-out hard chain 17): modules 4 and 5 at 0.995 and 0.981, and one
    # proposal at 0.751 over the lower half of 4 and the upper half of 5; module 3 overlaps 4 at their plate
    module3, module4, module5 = [162, 227, 239, 315], [120, 304, 209, 385], [82, 362, 168, 440]
    across = [99, 312, 193, 445]
    boxes = np.array([module3, module4, module5, across], float)
    assert covered_share(boxes[3], boxes[1:2]) < 0.6 and covered_share(boxes[3], boxes[2:3]) < 0.6  # neither alone
    assert covered_share(boxes[3], boxes[1:3]) > 0.6  # but the two together
    assert covered_share(boxes[1], boxes[[0, 2]]) < 0.3  # a real module: its neighbours cover only its plates
    assert sorted(suppress_contained(boxes, np.array([0.999, 0.995, 0.981, 0.751])).tolist()) == [0, 1, 2]
    assert covered_share(np.array([0.0, 0, 10, 10]), np.array([[0.0, 0, 5, 10]])) == 0.5
