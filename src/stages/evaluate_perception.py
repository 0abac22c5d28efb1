"""Stage `evaluate_perception`: both segmenters and the whole perception chain on held-out captures.

    python -m src.stages.evaluate_perception --models models --coco data/coco \
        --heldout data/capture/heldout --out reports/segmenters/metrics.json

Held-out images are fresh sim captures with their own seed, never trained on. Reports COCO AP of
each segmenter, how often the module count is right (per N, blind and with the count known), whether the
extractor's order matches the true module order, and the IoU of the module masks and of the learned L/C/R
masks against ground truth cut with the same windows. The same for the held-out hard chains (`hard`:
strongly bent, in depth as much as sideways), with a figure of them: every detected module outlined and
numbered, every missed one marked.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from src.config import load_perception_chain
from src.core.labels import MUSCLES
from src.data import atomic
from src.data.capture import read_manifest
from src.experiments import plots
from src.perception.extractor import box_iou
from src.perception.pipeline import LearnedPerception, gt_module_boxes, gt_module_masks, gt_patch_masks
from src.perception.segmenter import default_device, ran_on
from src.perception.train import evaluate_coco

log = logging.getLogger("evaluate_perception")


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 1.0


HARD_FIGURE_COLUMNS = 5  # hard chains shown per module count


def chain_outline(image: np.ndarray, labels: np.ndarray, boxes: np.ndarray,
                  masks: np.ndarray) -> tuple[np.ndarray, str]:
    """`image` with each detected module (count known) outlined and numbered top to bottom, and each true module
    no detection covers boxed in red; and a note naming the misses."""
    out = image.copy()
    for i, mask in enumerate(masks):
        contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(out, contours, -1, (0, 200, 255), 2)
        x0, y0, x1, y1 = boxes[i].astype(int)
        cv2.putText(out, str(i + 1), (x1 + 4, (y0 + y1) // 2), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (0, 200, 255), 2)
    modules, gt_boxes = gt_module_boxes(labels)
    covered = box_iou(boxes, gt_boxes).max(0) > 0.5 if len(boxes) else np.zeros(len(modules), bool)
    for box in gt_boxes[~covered]:
        x0, y0, x1, y1 = box.astype(int)
        cv2.rectangle(out, (x0, y0), (x1, y1), (255, 0, 0), 3)
    missed = [str(m + 1) for m, ok in zip(modules, covered, strict=True) if not ok]
    return out, "" if not missed else f"missed module {', '.join(missed)}"


def hard_figure(path: Path, cells: dict[int, list[tuple[np.ndarray, str]]]) -> Path | None:
    """The hard chains' outlines, one row per module count."""
    if not cells:
        return None
    ns = sorted(cells)
    return plots.overlay_grid(path, [[img for img, _ in cells[n]] for n in ns], [f"N={n}" for n in ns],
                              [str(j + 1) for j in range(max(len(cells[n]) for n in ns))],
                              "Held-out hard chains: detected modules (count known) outlined and numbered, misses "
                              "boxed red", [[note for _, note in cells[n]] for n in ns])


def evaluate_chain(perception: LearnedPerception, heldout: Path,
                   on_image: Callable[[dict, np.ndarray, np.ndarray, tuple], None] | None = None) -> dict:
    """Module count, order, module and L/C/R mask IoU of the learned chain on held-out whole-body images; the count
    both blind (from the image alone) and known (as in a control run: filled, then completed along the chain).
    `on_image(record, image, labels, (boxes, masks))` sees each image with its known-count module detections."""
    count_ok, known_ok, order_ok, n_images = defaultdict(int), defaultdict(int), [], defaultdict(int)
    ious = {m: [] for m in MUSCLES}
    module_ious: list[float] = []
    missing = 0
    for rec in tqdm(read_manifest(heldout), desc=f"{heldout.name} chains", unit="img"):
        image = atomic.read_png(heldout / rec["file"])
        labels = atomic.read_png(heldout / "labels" / rec["file"], rgb=False)
        n = rec["n_modules"]
        n_images[n] += 1
        known = perception.detect_modules(image, keep=n)  # the count needs the module segmenter only
        known_ok[n] += int(len(known[0]) == n)
        if on_image is not None:
            on_image(rec, image, labels, known)
        obs = perception.observe(image)
        modules, gt_boxes = gt_module_boxes(labels)
        if obs.n_modules != n:
            continue
        count_ok[n] += 1
        iou = box_iou(obs.boxes, gt_boxes)
        matched = iou.argmax(1)
        order_ok.append(bool(np.array_equal(matched, np.arange(n)) and (iou.max(1) > 0.5).all()))
        gt = gt_patch_masks(labels, [modules[j] for j in matched], obs.windows, perception.patch.size)
        gt_modules = gt_module_masks(labels)
        for i in range(n):
            module_ious.append(mask_iou(obs.module_masks[i], gt_modules[matched[i]]))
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
        "module_mask_iou": round(float(np.mean(module_ious)) if module_ious else 0.0, 4),
        "missing_channels": missing,
        "images": total,
    }


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--models", default="models")
    ap.add_argument("--coco", default="data/coco")
    ap.add_argument("--heldout", default="data/capture/heldout")
    ap.add_argument("--hard", default="data/capture/hard")
    ap.add_argument("--out", default="reports/segmenters/metrics.json")
    ap.add_argument("--figure", default="reports/segmenters/hard_chains.png")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    started, models, coco = time.perf_counter(), Path(args.models), Path(args.coco)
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
    hard_cells: dict[int, list[tuple[np.ndarray, str]]] = defaultdict(list)

    def outline(rec: dict, image: np.ndarray, labels: np.ndarray, known: tuple) -> None:
        if len(hard_cells[rec["n_modules"]]) < HARD_FIGURE_COLUMNS:
            hard_cells[rec["n_modules"]].append(chain_outline(image, labels, *known))

    metrics["hard"] = evaluate_chain(perception, Path(args.hard), outline)
    metrics["module_score_thresh"] = perception.module_score
    hard_figure(Path(args.figure), hard_cells)
    atomic.write_json(args.out, metrics | ran_on(started))
    log.info("%s", json.dumps(metrics))


if __name__ == "__main__":
    main()
