"""Stage `actuator_patches`: patches cut by the module extractor for the actuator segmenter's data set.

    python -m src.stages.actuator_patches --section actuator_patches \
        --module-segmenter models/module_segmenter.pt --poses data/capture/poses --out data/actuator_patches

The paper's set: patches of multi-module images plus single-module patches, both cut with the
trained module segmenter (so the actuator segmenter learns on what the extractor really delivers).
On the sim each patch gets LabelMe JSON from ground truth (left/center/right polygons of its own
module); on the hardware rig the stage writes the patches and people annotate them with LabelMe.
On the sim, detections that match no true module are dropped; an image where none is left is cut
with its true boxes instead, and summary.json counts how often (an untrained smoke-profile detector
finds nothing; a trained one should need this rarely).
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

import numpy as np
from tqdm import tqdm

from src.config import load_params, load_perception_chain
from src.core import labels as L
from src.core.labels import MUSCLES
from src.data import atomic
from src.data.capture import read_manifest
from src.data.labelme import labelme_document, mask_polygons
from src.perception.extractor import PatchConfig, box_iou, crop_maps, extract_patches
from src.perception.pipeline import gt_module_boxes
from src.perception.segmenter import default_device, load_segmenter
from src.perception.train import predict

log = logging.getLogger("actuator_patches")


def patch_shapes(label_patch: np.ndarray, module: int) -> list[dict]:
    """LabelMe shapes of one module's muscles in its patch; split parts of a muscle share a group."""
    shapes = []
    for c, name in enumerate(MUSCLES):
        for poly in mask_polygons(label_patch == L.muscle_code(module, c)):
            shapes.append({"label": name, "points": poly, "group_id": 1, "description": "",
                           "shape_type": "polygon", "flags": {}, "mask": None})
    return shapes


def cut_patches(params: dict, patch: PatchConfig, segmenter: str | Path, poses: str | Path,
                out: str | Path) -> dict:
    poses, out = Path(poses), Path(out)
    patch_dir = out / "patches"  # LabelMe folder (the COCO stage reads it); summary.json stays outside
    device = default_device()
    model, cfg = load_segmenter(segmenter, device)
    rng = np.random.default_rng(int(params["seed"]))
    records = read_manifest(poses)
    if not records:
        raise FileNotFoundError(f"{poses}: no captured poses (manifest.jsonl missing or empty)")
    singles = [r for r in records if r["n_modules"] == 1]
    multis = [r for r in records if r["n_modules"] > 1]
    n_single = min(int(params["single_module"]), len(singles))
    chosen_single = [singles[i] for i in sorted(rng.choice(len(singles), n_single, replace=False))]
    # multi-module images: sample images first, then one module in each (spreads over positions)
    n_multi = min(int(params["multi_module"]), len(multis))
    chosen_multi = [multis[i] for i in sorted(rng.choice(len(multis), n_multi, replace=False))]
    skipped, fallbacks, written = [], 0, 0
    for rec in tqdm(chosen_single + chosen_multi, desc="patches", unit="img"):
        image = atomic.read_png(poses / rec["file"])
        det = predict(model, [image], device)[0]
        boxes = det["boxes"][det["scores"] >= float(cfg["score_thresh"])]
        label_path = poses / "labels" / rec["file"]
        labels = atomic.read_png(label_path, rgb=False) if label_path.exists() else None
        modules, gt_boxes = gt_module_boxes(labels) if labels is not None else ([], np.zeros((0, 4)))
        if labels is not None and len(boxes):  # keep only detections that are a true module
            boxes = boxes[box_iou(boxes, gt_boxes).max(1, initial=0) >= 0.5]
        if len(boxes) == 0 and modules:
            boxes, fallbacks = gt_boxes, fallbacks + 1  # the sim can still label this image: use true boxes
        if len(boxes) == 0:
            skipped.append({"id": rec["id"], "why": "no module detected"})
            continue
        pick = int(rng.integers(len(boxes)))
        patches, windows = extract_patches(image, boxes[pick:pick + 1], patch)
        name = f"{rec['id']}_d{pick}"
        atomic.write_png(patch_dir / f"{name}.png", patches[0])
        written += 1
        if labels is None:
            continue  # hardware rig: people annotate the patch with LabelMe
        module = modules[int(box_iou(boxes[pick:pick + 1], gt_boxes)[0].argmax())]
        label_patch = crop_maps(labels, windows, patch.size)[0]
        atomic.write_png(patch_dir / "labels" / f"{name}.png", label_patch)
        doc = labelme_document(f"{name}.png", patch.size, patch.size, patch_shapes(label_patch, module))
        atomic.write_json(patch_dir / f"{name}.json", doc)
    summary = {"written": written, "skipped": len(skipped), "skipped_ids": skipped,
               "images_cut_with_true_boxes": fallbacks,
               "single_module_images": n_single, "multi_module_images": n_multi, "patch": patch.as_dict()}
    atomic.write_json(out / "summary.json", summary)
    return summary


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--section", default="actuator_patches", help="params.yaml section (sizes, seed)")
    ap.add_argument("--module-segmenter", required=True)
    ap.add_argument("--poses", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--params", default="params.yaml")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    patch = PatchConfig.from_dict(load_perception_chain()["patches"])
    summary = cut_patches(load_params(args.section, args.params), patch, args.module_segmenter, args.poses, args.out)
    log.info("%s: %d patches, %d skipped", args.out, summary["written"], summary["skipped"])
    print(json.dumps({k: v for k, v in summary.items() if k != "skipped_ids"}))


if __name__ == "__main__":
    main()
