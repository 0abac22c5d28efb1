"""Stage `evaluate_perception`: both segmenters and the whole perception chain on held-out captures.

    python -m src.stages.evaluate_perception --models models --coco data/coco \
        --heldout data/capture/heldout --out reports/segmenters/metrics.json

Held-out images are fresh sim captures with their own seed, never trained on. Reports COCO AP of
each segmenter, how often the module count is right (per N), whether the extractor's order matches
the true module order, and the IoU of the learned L/C/R masks against ground truth cut with the same
windows.
"""

from __future__ import annotations

import argparse
import json
import logging
from collections import defaultdict
from pathlib import Path

import numpy as np
from tqdm import tqdm

from src.config import load_perception_chain
from src.core.labels import MUSCLES
from src.data import atomic
from src.data.capture import read_manifest
from src.perception.extractor import box_iou
from src.perception.pipeline import LearnedPerception, gt_module_boxes, gt_patch_masks
from src.perception.segmenter import default_device
from src.perception.train import evaluate_coco

log = logging.getLogger("evaluate_perception")


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 1.0


def evaluate_chain(perception: LearnedPerception, heldout: Path) -> dict:
    """Module count, order and L/C/R mask IoU of the learned chain on held-out whole-body images; the count both
    blind (from the image alone) and known (as in a control run: filled, then completed along the chain)."""
    count_ok, known_ok, order_ok, n_images = defaultdict(int), defaultdict(int), [], defaultdict(int)
    ious = {m: [] for m in MUSCLES}
    missing = 0
    for rec in tqdm(read_manifest(heldout), desc="held-out chain", unit="img"):
        image = atomic.read_png(heldout / rec["file"])
        labels = atomic.read_png(heldout / "labels" / rec["file"], rgb=False)
        n = rec["n_modules"]
        n_images[n] += 1
        known_ok[n] += int(perception.observe(image, keep=n).n_modules == n)
        obs = perception.observe(image)
        modules, gt_boxes = gt_module_boxes(labels)
        if obs.n_modules != n:
            continue
        count_ok[n] += 1
        iou = box_iou(obs.boxes, gt_boxes)
        matched = iou.argmax(1)
        order_ok.append(bool(np.array_equal(matched, np.arange(n)) and (iou.max(1) > 0.5).all()))
        gt = gt_patch_masks(labels, [modules[j] for j in matched], obs.windows, perception.patch.size)
        for i in range(n):
            missing += int((~obs.found[i]).sum())
            for c, name in enumerate(MUSCLES):
                ious[name].append(mask_iou(obs.masks[i, c], gt[i, c]))
    total = sum(n_images.values())
    return {
        "module_count_accuracy": round(sum(count_ok.values()) / max(total, 1), 4),
        "module_count_accuracy_by_n": {str(n): round(count_ok[n] / n_images[n], 4) for n in sorted(n_images)},
        "module_count_accuracy_known_n": round(sum(known_ok.values()) / max(total, 1), 4),
        "module_count_accuracy_known_n_by_n": {str(n): round(known_ok[n] / n_images[n], 4) for n in sorted(n_images)},
        "order_accuracy": round(float(np.mean(order_ok)) if order_ok else 0.0, 4),
        "actuator_mask_iou": {k: round(float(np.mean(v)) if v else 0.0, 4) for k, v in ious.items()},
        "missing_channels": missing,
        "heldout_images": total,
    }


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--models", default="models")
    ap.add_argument("--coco", default="data/coco")
    ap.add_argument("--heldout", default="data/capture/heldout")
    ap.add_argument("--out", default="reports/segmenters/metrics.json")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    models, coco = Path(args.models), Path(args.coco)
    device = default_device()
    keys = ("segm_AP", "segm_AP50", "bbox_AP", "bbox_AP50", "images")
    metrics = {}
    for name, ckpt, data in (("module", "module_segmenter.pt", "heldout_modules"),
                             ("actuator", "actuator_segmenter.pt", "heldout_actuators")):
        ap_ = evaluate_coco(models / ckpt, coco / data / "val.json", device)
        metrics[name] = {k: ap_[k] for k in keys}
    chain = load_perception_chain()
    perception = LearnedPerception(models / "module_segmenter.pt", models / "actuator_segmenter.pt", str(device),
                                   float(chain["module_score_thresh"]), float(chain["module_fill_floor"]),
                                   chain["module_chain_floor"])
    metrics |= evaluate_chain(perception, Path(args.heldout))
    metrics["module_score_thresh"] = perception.module_score
    atomic.write_json(args.out, metrics)
    log.info("%s", json.dumps(metrics))


if __name__ == "__main__":
    main()
