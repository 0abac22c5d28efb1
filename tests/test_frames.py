"""Canonical module frames: the plate line, rotation invariance down the chain, the box frame untouched."""

import math

import cv2
import numpy as np
import pytest

from src.core import labels as L
from src.perception.extractor import PatchConfig
from src.perception.frames import FrameConfig, canonical_matrices, module_bases
from src.perception.pipeline import OraclePerception, gt_module_masks

H, W = 400, 300
LENGTH, GAP = 60.0, 4.0


def draw_module(image: np.ndarray, labels: np.ndarray, module: int, base: tuple[float, float],
                angle_deg: float, colour: tuple[int, int, int] = (120, 80, 50)) -> tuple[float, float]:
    """Three 8-px-wide muscles hanging from `base` at `angle_deg` (0: straight down) and the dark plate below
    them; returns the next module's base."""
    a = math.radians(angle_deg)
    down, across = np.array([-math.sin(a), math.cos(a)]), np.array([math.cos(a), math.sin(a)])

    def quad(top: np.ndarray, half_width: float, length: float) -> np.ndarray:
        end = top + length * down
        return np.round(np.array([top - half_width * across, top + half_width * across, end + half_width * across,
                                  end - half_width * across])).astype(np.int32)

    for c, offset in enumerate((-12.0, 0.0, 12.0)):
        poly = quad(np.array(base) + offset * across, 4.0, LENGTH)
        cv2.fillPoly(labels, [poly], L.muscle_code(module, c))
        cv2.fillPoly(image, [poly], colour)
    plate = quad(np.array(base) + LENGTH * down, 18.0, GAP)
    cv2.fillPoly(labels, [plate], L.PLATE + module)
    cv2.fillPoly(image, [plate], (15, 15, 15))
    bottom = np.array(base) + (LENGTH + GAP) * down
    return float(bottom[0]), float(bottom[1])


def chain(angles: list[float], base=(150.0, 60.0), mount_deg: float | None = None,
          colours: list[tuple[int, int, int]] | None = None,
          mount_px: tuple[float, float] = (60.0, 16.0)) -> tuple[np.ndarray, np.ndarray]:
    """`mount_deg`: also draw the rig's mount, a `mount_px` (width, height) grey box the first module hangs from,
    at that angle; `colours`: one muscle colour per module (default: all brown)."""
    image, labels = np.full((H, W, 3), 150, np.uint8), np.zeros((H, W), np.uint8)
    if mount_deg is not None:
        box = cv2.boxPoints(((base[0], base[1] - mount_px[1] / 2), mount_px, mount_deg)).round().astype(np.int32)
        cv2.fillPoly(labels, [box], L.MOUNT)
        cv2.fillPoly(image, [box], (90, 90, 92))
    for m, a in enumerate(angles):
        base = draw_module(image, labels, m, base, a, *([colours[m]] if colours else []))
    return image, labels


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


SIZES = {"band_frac": 0.05, "keep_dilate_frac": 0.03}
CFG = FrameConfig(kind="canonical", window_frac=0.25, base_y=0.12, image_height=H, **SIZES)
ORACLE = OraclePerception(PatchConfig(size=64, margin=0.15, feather=0.12))


def test_base_line_follows_the_dark_plate_between_modules():
    image, labels = chain([20.0, 20.0, -10.0, -10.0])  # a module's bottom plate is square to it
    _, angles = module_bases(gt_module_masks(labels), band_px=4.0, image=image)
    assert angles[0] == 0.0  # module 1 hangs from the level mount
    assert math.degrees(angles[1]) == pytest.approx(20.0, abs=2.0)
    assert math.degrees(angles[3]) == pytest.approx(-10.0, abs=2.0)


def rotated(image: np.ndarray, labels: np.ndarray, deg: float) -> tuple[np.ndarray, np.ndarray]:
    """The whole picture turned about its centre, as by a camera rolled about its axis."""
    mat = cv2.getRotationMatrix2D((W / 2, H / 2), deg, 1.0)
    return (cv2.warpAffine(image, mat, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE),
            cv2.warpAffine(labels, mat, (W, H), flags=cv2.INTER_NEAREST, borderValue=0))


def test_module_one_follows_the_mount_when_the_camera_rolls():
    image, labels = chain([10.0, -10.0], mount_deg=0.0)
    level_points, level = module_bases(gt_module_masks(labels), band_px=5.0, image=image)
    assert level[0] == 0.0  # a level mount: exactly the level frame the training grid was cut in
    _, slight = module_bases(gt_module_masks(labels), band_px=5.0, image=chain([10.0, -10.0], mount_deg=0.5)[0])
    assert slight[0] == 0.0  # within MOUNT_MIN_ROLL_DEG: level
    turned_img, turned_lab = rotated(image, labels, 30.0)
    points, turned = module_bases(gt_module_masks(turned_lab), band_px=5.0, image=turned_img)
    assert math.degrees(turned[0]) == pytest.approx(-30.0, abs=1.5)  # counter-clockwise on screen (y points down)
    assert math.degrees(turned[1] - turned[0]) == pytest.approx(math.degrees(level[1] - level[0]), abs=2.0)
    mat = cv2.getRotationMatrix2D((W / 2, H / 2), 30.0, 1.0)
    assert np.abs(level_points @ mat[:, :2].T + mat[:, 2] - points).max() < 3.0  # the same base points, turned
    upright, rolled = ORACLE.observe(image, labels, CFG), ORACLE.observe(turned_img, turned_lab, CFG)
    # without a mount in view the camera's roll cannot be read: module 1 is cut level, so it looks bent
    bare_img, bare_lab = rotated(*chain([10.0, -10.0]), 30.0)
    _, bare = module_bases(gt_module_masks(bare_lab), band_px=5.0, image=bare_img)
    bare_masks = ORACLE.observe(bare_img, bare_lab, CFG).masks
    assert bare[0] == 0.0
    _, post = module_bases(gt_module_masks(labels), band_px=5.0, image=chain([10.0, -10.0], mount_deg=90.0)[0])
    assert post[0] == 0.0  # an upright bar above the module is not a rolled mount
    for c in range(3):  # 5-px-wide muscles: a pixel of base shift costs IoU
        assert iou(upright.masks[0, c], rolled.masks[0, c]) > 0.5 > 0.3 > iou(upright.masks[0, c], bare_masks[0, c])
        assert iou(upright.masks[1, c], rolled.masks[1, c]) > 0.7


@pytest.mark.parametrize("mount_px, reads_roll", [((60.0, 33.0), True), ((40.0, 36.0), False)])
def test_a_mount_about_twice_as_wide_as_tall_gives_the_roll(mount_px, reads_roll):
    """The sim's mount with its dark front face reads about 2 : 1, under 2 : 1 when the module mask misses a
    muscle (a rolled camera's miscount); a blob near square has no edge to read."""
    image, labels = rotated(*chain([10.0, -10.0], mount_deg=0.0, mount_px=mount_px), 30.0)
    _, angles = module_bases(gt_module_masks(labels), band_px=5.0, image=image)
    if reads_roll:
        assert math.degrees(angles[0]) == pytest.approx(-30.0, abs=1.5)
    else:
        assert angles[0] == 0.0


def test_learned_perception_looks_at_a_rolled_camera_level(tmp_path, monkeypatch):
    import src.perception.pipeline as pipeline
    from src.perception.extractor import mask_box
    from tests.test_experiments_support import write_untrained_segmenters

    write_untrained_segmenters(tmp_path)  # real checkpoints; the detections are replaced below
    colours = [(120, 80, 50), (160, 110, 40)]
    image, labels = chain([10.0, -10.0], mount_deg=0.0, colours=colours)
    seen = []

    def detect_by_colour(img: np.ndarray, keep: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """A module detector that finds every module whatever the roll: its muscle colour."""
        seen.append(img)
        masks = np.stack([np.abs(img.astype(int) - c).max(-1) <= 3 for c in colours])
        return np.stack([mask_box(m) for m in masks]), masks

    perception = pipeline.LearnedPerception(tmp_path / "module_segmenter.pt", tmp_path / "actuator_segmenter.pt", "cpu")
    monkeypatch.setattr(perception, "detect_modules", detect_by_colour)
    monkeypatch.setattr(pipeline, "predict", lambda model, images, device: [
        {"masks": np.zeros((0, 1, 1)), "scores": np.zeros(0), "labels": np.zeros(0, int)} for _ in images])
    upright = perception.observe(image, CFG)
    assert len(seen) == 1  # a level mount: one look
    turned_img, _ = rotated(image, labels, 30.0)
    rolled = perception.observe(turned_img, CFG)
    assert len(seen) == 3 and rolled.n_modules == 2  # a second look, through the levelled image
    roll = np.vstack([cv2.getRotationMatrix2D((W / 2, H / 2), 30.0, 1.0), [0, 0, 1]])
    for m in range(2):  # the same patch frames as the upright camera's, mapped through the roll
        got = rolled.matrices[m] @ roll
        assert np.abs(got[:, :2] - upright.matrices[m][:, :2]).max() < 0.02
        assert np.abs(got[:, 2] - upright.matrices[m][:, 2]).max() < 3.0  # patch px (two resamplings fray the bars)
    turned_masks = detect_by_colour(turned_img)[1]
    assert rolled.module_masks.shape == (2, H, W) and (rolled.module_masks[0] & turned_masks[0]).sum() > 100


def test_a_tilted_chain_module_looks_like_a_single_module():
    single_img, single_lab = chain([0.0])
    tilted_img, tilted_lab = chain([30.0, 30.0])  # module 2 hangs 30° off vertical
    single, tilted = ORACLE.observe(single_img, single_lab, CFG), ORACLE.observe(tilted_img, tilted_lab, CFG)
    assert single.frame == tilted.frame == "canonical" and tilted.windows is None and tilted.matrices.shape == (2, 2, 3)
    single_box, tilted_box = ORACLE.observe(single_img, single_lab), ORACLE.observe(tilted_img, tilted_lab)
    assert single_box.frame == "box" and single_box.windows is not None
    for c in range(3):
        a, b = single.masks[0, c], tilted.masks[1, c]
        assert a.sum() > 50 and iou(a, b) > 0.7, f"channel {c}: {iou(a, b)}"
        # the paper's box frame shows the same module rotated and rescaled (IoU ≈ 0.2 here)
        assert iou(single_box.masks[0, c], tilted_box.masks[1, c]) < 0.4
    # neighbours are blended away: above its base, module 2's canonical patch is background (its box patch not)
    assert (tilted.patches[1, :2] == 150).all() and not (tilted_box.patches[1, :2] == 150).all()


def test_canonical_frame_refuses_another_camera_height():
    own = np.zeros((1, H + 80, W), bool)
    own[0, 50:100, 100:140] = True
    with pytest.raises(ValueError, match=f"{H}-px-high"):
        canonical_matrices(own, CFG, 64)


def test_unknown_frame_keys_and_kinds_are_named():
    with pytest.raises(ValueError, match="window"):
        FrameConfig.from_dict({"kind": "canonical", "window": 0.2})
    with pytest.raises(ValueError, match="polar"):
        FrameConfig.from_dict({"kind": "polar"})
    with pytest.raises(ValueError, match="needs band_frac, keep_dilate_frac .params.yaml mask_dataset_ours.frame"):
        FrameConfig.from_dict({"kind": "canonical", "window_frac": 0.2, "base_y": 0.1})
    assert FrameConfig.from_dict(None).kind == "box"  # the paper's frame has nothing to set


def test_module_detector_keeps_the_best_n_and_makes_masks_disjoint(tmp_path, monkeypatch):
    import src.perception.pipeline as pipeline
    from tests.test_experiments_support import write_untrained_segmenters

    write_untrained_segmenters(tmp_path)  # a real checkpoint; its predictions are replaced below

    probs = np.zeros((3, 40, 20), np.float32)
    probs[0, 2:14], probs[1, 12:26], probs[2, 24:38] = 0.9, 0.8, 0.95  # rows overlap at 12-13 and 24-25
    boxes = np.array([[0, 2, 20, 14], [0, 12, 20, 26], [0, 24, 20, 38]], float)
    det = {"boxes": boxes, "scores": np.array([0.99, 0.75, 0.98]), "labels": np.ones(3, int), "masks": probs}
    monkeypatch.setattr(pipeline, "predict", lambda model, images, device: [det])
    detector = pipeline.ModuleDetector(tmp_path / "module_segmenter.pt", "cpu", score_thresh=0.5)
    boxes_all, masks_all = detector.detect(np.zeros((40, 20, 3), np.uint8))
    assert len(masks_all) == 3 and not (masks_all.sum(0) > 1).any()  # disjoint
    assert not masks_all[1, 24:26].any()  # the overlap goes to the more probable module
    kept_boxes, kept = detector.detect(np.zeros((40, 20, 3), np.uint8), keep=2)
    assert len(kept) == 2 and kept_boxes[:, 1].tolist() == [2.0, 24.0]  # the best two, top to bottom
    assert kept[1, 24:26].all()


def test_a_known_module_count_is_filled_from_below_the_threshold_but_never_displaces(tmp_path, monkeypatch):
    import src.perception.pipeline as pipeline
    from tests.test_experiments_support import write_untrained_segmenters

    write_untrained_segmenters(tmp_path)
    probs = np.zeros((4, 60, 20), np.float32)
    probs[0, 2:14], probs[1, 14:28], probs[2, 28:42], probs[3, 42:56] = 0.9, 0.9, 0.9, 0.9
    boxes = np.array([[0, 2, 20, 14], [0, 14, 20, 28], [0, 28, 20, 42], [0, 42, 20, 56]], float)
    det = {"boxes": boxes, "scores": np.array([0.99, 0.98, 0.66, 0.3]), "labels": np.ones(4, int), "masks": probs}
    monkeypatch.setattr(pipeline, "predict", lambda model, images, device: [det])
    image = np.zeros((60, 20, 3), np.uint8)
    detector = pipeline.ModuleDetector(tmp_path / "module_segmenter.pt", "cpu", score_thresh=0.7, fill_floor=0.5)
    assert len(detector.detect(image)[0]) == 2  # the count unknown: the threshold alone
    assert detector.detect(image, keep=3)[0][:, 1].tolist() == [2.0, 14.0, 28.0]  # 0.66 fills the third
    assert len(detector.detect(image, keep=4)[0]) == 3  # 0.3 is under the floor: still a miscount
    assert len(detector.detect(image, keep=2)[0]) == 2  # enough passed: nothing below joins
    unfilled = pipeline.ModuleDetector(tmp_path / "module_segmenter.pt", "cpu", score_thresh=0.7)
    assert len(unfilled.detect(image, keep=3)[0]) == 2
    det["scores"] = np.array([0.99, 0.98, 0.95, 0.66])  # three passed: a fourth proposal cannot displace one
    assert detector.detect(image, keep=3)[0][:, 1].tolist() == [2.0, 14.0, 28.0]


def test_a_known_module_count_drops_a_stray_proposal_before_the_masks_are_formed(tmp_path, monkeypatch):
    import src.perception.pipeline as pipeline
    from src.control.perception import FramePerception
    from src.rig.base import Frame
    from tests.test_experiments_support import write_untrained_segmenters

    write_untrained_segmenters(tmp_path)
    probs = np.zeros((3, 40, 20), np.float32)
    probs[0, 2:14], probs[1, 8:30], probs[2, 24:38] = 0.9, 0.8, 0.95  # a stray spanning both real modules
    module_det = {"boxes": np.array([[0, 2, 20, 14], [0, 8, 20, 30], [0, 24, 20, 38]], float),
                  "scores": np.array([0.99, 0.72, 0.98]), "labels": np.ones(3, int), "masks": probs}
    no_muscles = {"boxes": np.zeros((0, 4)), "scores": np.zeros(0), "labels": np.zeros(0, int),
                  "masks": np.zeros((0, 96, 96), np.float32)}

    def predict(model, images, device):  # the module segmenter sees one whole image, the actuator one patch each
        return [module_det] if images[0].shape[:2] == (40, 20) else [no_muscles] * len(images)

    monkeypatch.setattr(pipeline, "predict", predict)
    perception = FramePerception("learned", module_ckpt=tmp_path / "module_segmenter.pt",
                                 actuator_ckpt=tmp_path / "actuator_segmenter.pt", module_score_thresh=0.7)
    frame = Frame(image=np.zeros((40, 20, 3), np.uint8), volts=np.zeros((2, 3)))
    assert perception.observe(frame).n_modules == 3  # count unknown: the stray is a module
    seen = perception.observe(frame, n_modules=2)
    assert seen.n_modules == 2 and seen.boxes[:, 1].tolist() == [2.0, 24.0]
    assert seen.module_masks[0, 2:14].all() and seen.module_masks[1, 24:38].all()  # nothing left to the stray


def test_the_side_view_fills_the_front_count_with_a_module_it_scores_low(tmp_path, monkeypatch):
    import shutil

    import src.perception.pipeline as pipeline
    from src.control.perception import FramePerception
    from src.rig.base import Frame
    from tests.test_experiments_support import write_untrained_segmenters

    write_untrained_segmenters(tmp_path)
    shutil.copy(tmp_path / "module_segmenter.pt", tmp_path / "module_segmenter_side.pt")
    probs = np.zeros((3, 40, 20), np.float32)
    probs[0, 2:20], probs[1, 20:38], probs[2, 26:30] = 0.9, 0.9, 0.9
    front = {"boxes": np.array([[0, 2, 20, 20], [0, 20, 20, 38]], float), "scores": np.array([0.99, 0.98]),
             "labels": np.ones(2, int), "masks": probs[:2]}
    side = {"boxes": np.array([[0, 2, 20, 20], [0, 20, 20, 38], [0, 26, 20, 30]], float),  # far module, a part of it
            "scores": np.array([0.98, 0.3, 0.15]), "labels": np.ones(3, int), "masks": probs}
    no_muscles = {"boxes": np.zeros((0, 4)), "scores": np.zeros(0), "labels": np.zeros(0, int),
                  "masks": np.zeros((0, 96, 96), np.float32)}

    def predict(model, images, device):  # front image all 0, side image all 1, patches otherwise
        if images[0].shape[:2] != (40, 20):
            return [no_muscles] * len(images)
        return [front] if images[0].max() == 0 else [side]

    monkeypatch.setattr(pipeline, "predict", predict)
    frame = Frame(image=np.zeros((40, 20, 3), np.uint8), volts=np.zeros((2, 3)),
                  views={"side": np.ones((40, 20, 3), np.uint8)})
    side_frame = FrameConfig(kind="canonical", window_frac=0.18, base_y=0.12, image_height=40, **SIZES)

    def perception(floor):
        return FramePerception("learned", module_ckpt=tmp_path / "module_segmenter.pt",
                               actuator_ckpt=tmp_path / "actuator_segmenter.pt", module_score_thresh=0.7,
                               side_frame=side_frame, side_module_ckpt=tmp_path / "module_segmenter_side.pt",
                               side_score_floor=floor)

    assert len(perception(None).observe(frame, n_modules=2).side_masks) == 1  # the far module is missed
    seen = perception(0.2).observe(frame, n_modules=2)
    assert seen.n_modules == 2 and len(seen.side_masks) == 2 and seen.side_masks.any(axis=(1, 2, 3)).all()
