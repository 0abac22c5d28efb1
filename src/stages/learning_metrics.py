"""Stage `learning_metrics`: both controllers and the reconstructor on held-out pairs.

    python -m src.stages.learning_metrics --models models --data data/learning --out reports/learning/metrics.json

Held-out = the grid samples that the split (stored in every checkpoint) kept out of training, for
every controller alike. "Clean" pairs are two un-augmented held-out samples; "augmented" pairs are
drawn from the held-out samples' augmented copies — what a downstream module looks like. Ours is
measured on its own (canonical-frame) sets, on random pairs as the paper's and on near pairs (the
partner within its training radius), where the current state matters; their sets include the
tilted-base and the passive-neighbour grids, so their random pairs are also measured on the level samples
alone and on the passive-neighbour samples alone, and near pairs on the level samples alone (all that the
one-camera `ours` trains on).
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

import numpy as np
import torch

from src.config import load_params
from src.data import atomic
from src.learning.augment import LEVEL, capture_of
from src.learning.maskset import MaskSet, load_maskset
from src.learning.models import MaskFiller, VoltageEstimator
from src.learning.train import PairSampler, evaluate_controller, reconstruction_scores, split_by_base
from src.perception.segmenter import default_device

log = logging.getLogger("learning_metrics")


def held_out(ms: MaskSet, meta: dict) -> np.ndarray:
    return split_by_base(ms.base, meta["split"]["val_fraction"], meta["split"]["seed"])[1]


def paper_controllers(models: Path, clean: MaskSet, augmented: MaskSet, p: dict, rng: np.random.Generator,
                      device: torch.device, metrics: dict) -> None:
    """The paper's controllers (with and without augmentation) on random held-out pairs."""
    n = int(p["pairs"])
    for name, key in (("controller_paper", "controller"), ("controller_paper_noaug", "controller_noaug")):
        ctrl = VoltageEstimator.load(models / f"{name}.pt", device)
        for suffix, ms in (("", clean), ("_augmented_pairs", augmented)):
            idx = held_out(ms, ctrl.meta)
            res = evaluate_controller(ctrl, ms, rng.choice(idx, n), rng.choice(idx, n), int(p["seed"]))
            metrics[f"{key}_val_mae_volts{suffix}"] = res["mae_volts"]
            metrics[f"{key}_val{suffix or '_clean_pairs'}"] = res


def our_controller(ctrl: VoltageEstimator, variant: str, suffix: str, ms: MaskSet, p: dict, rng: np.random.Generator,
                   metrics: dict) -> None:
    """One of our controllers on one of its mask sets: random and near pairs, and on the clean set the
    level-grid and passive-neighbour subsets too."""
    n, seed = int(p["pairs"]), int(p["seed"])
    near = ctrl.meta.get("near_pairs", {"fraction": 1.0, "radius_v": 1.0})
    idx = held_out(ms, ctrl.meta)
    res = evaluate_controller(ctrl, ms, rng.choice(idx, n), rng.choice(idx, n), seed)
    metrics[f"controller_{variant}_val_mae_volts{suffix}"] = res["mae_volts"]
    metrics[f"controller_{variant}_val{suffix or '_clean_pairs'}"] = res
    anchors, partners = PairSampler(idx, ms.volts, ms.base, 1.0, near["radius_v"])(rng, n)
    metrics[f"controller_{variant}_val_near_{'augmented' if suffix else 'clean'}_pairs"] = \
        evaluate_controller(ctrl, ms, anchors, partners, seed)
    # the level grid alone, as the paper's pairs are (the tilted-base samples are "pitch_*/...");
    # and the passive-neighbour grid alone ("context_pitch_*/..."), the closest to a chain module
    level = np.array([i for i in idx if capture_of(ms.ids[i]) == LEVEL])
    context = np.array([i for i in idx if capture_of(ms.ids[i]).startswith("context_")])
    for name, subset in (("level", level), ("context", context)):
        if not suffix and 0 < len(subset) < len(idx):
            metrics[f"controller_{variant}_val_{name}_pairs"] = evaluate_controller(
                ctrl, ms, rng.choice(subset, n), rng.choice(subset, n), seed)
    if not suffix and 0 < len(level) < len(idx):  # near pairs of the level grid: what `ours` trains on
        near_rng = np.random.default_rng([seed, 1])  # its own stream: the other figures stay put
        anchors, partners = PairSampler(level, ms.volts, ms.base, 1.0, near["radius_v"])(near_rng, n)
        metrics[f"controller_{variant}_val_near_level_pairs"] = evaluate_controller(ctrl, ms, anchors, partners, seed)


def our_controllers(models: Path, data: Path, p: dict, rng: np.random.Generator, device: torch.device,
                    metrics: dict) -> None:
    """Ours and ours_2view, each on its own base and augmented sets (skipped where either is missing)."""
    for variant, suffix_set in (("ours", "ours"), ("ours_2view", "2view")):
        base_set, aug_set = data / f"base_{suffix_set}.npz", data / f"augmented_{suffix_set}.npz"
        ckpt = models / f"controller_{variant}.pt"
        if not (ckpt.is_file() and base_set.is_file() and aug_set.is_file()):
            continue
        ctrl = VoltageEstimator.load(ckpt, device)
        for suffix, ms_path in (("", base_set), ("_augmented_pairs", aug_set)):
            our_controller(ctrl, variant, suffix, load_maskset(ms_path), p, rng, metrics)


def reconstructors(models: Path, data: Path, augmented: MaskSet, p: dict, rng: np.random.Generator,
                   device: torch.device, metrics: dict) -> None:
    """IoU and Dice of each reconstructor on held-out samples of its augmented set."""
    for name, ms_path in (("reconstructor", data / "augmented.npz"),
                          ("reconstructor_ours", data / "augmented_ours.npz")):
        if not (models / f"{name}.pt").is_file() or not ms_path.is_file():
            continue
        filler = MaskFiller.load(models / f"{name}.pt", device)
        ms = augmented if name == "reconstructor" else load_maskset(ms_path)
        idx = held_out(ms, filler.meta)
        sel = rng.choice(idx, min(int(p["pairs"]), len(idx)), replace=False)
        scores = reconstruction_scores(filler, ms.masks[sel], ms.volts[sel])
        metrics[f"{name}_val_iou"], metrics[f"{name}_val_dice"] = scores["iou"], scores["dice"]


def anchor_dependence(metrics: dict) -> dict:
    """Each controller's anchor dependence on clean pairs, and ours' on near pairs, gathered in one place."""
    out = {k: metrics[f"{k}_val_clean_pairs"]["anchor_dependence_volts"]
           for k in ("controller", "controller_noaug", "controller_ours", "controller_ours_2view")
           if f"{k}_val_clean_pairs" in metrics}
    for k in ("controller_ours", "controller_ours_2view"):
        for pairs, measured in (("near", "near_clean"), ("near_level", "near_level")):
            if f"{k}_val_{measured}_pairs" in metrics:
                out[f"{k}_{pairs}_pairs"] = metrics[f"{k}_val_{measured}_pairs"]["anchor_dependence_volts"]
    return out


def training_times(reports: Path) -> dict:
    """`train_s` of every training stage's report (None where the stage has not run)."""
    timing = {}
    for section in ("controller_paper", "controller_paper_noaug", "controller_ours", "controller_ours_2view",
                    "reconstructor", "reconstructor_ours"):
        train_report = reports / f"{section}.json"
        timing[section] = atomic.read_json(train_report, f"training report of {section}")["train_s"] \
            if train_report.exists() else None
    return timing


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--models", default="models")
    ap.add_argument("--data", default="data/learning")
    ap.add_argument("--out", default="reports/learning/metrics.json")
    ap.add_argument("--reports", default="reports/learning", help="where the training stages wrote train_s")
    ap.add_argument("--params", default="params.yaml")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    torch.set_flush_denormal(True)
    p = load_params("learning_metrics", args.params)
    models, data, device = Path(args.models), Path(args.data), default_device()
    clean, augmented = load_maskset(data / "noaug.npz"), load_maskset(data / "augmented.npz")
    rng = np.random.default_rng(int(p["seed"]))  # one stream through every measurement, in this order
    metrics: dict = {}
    paper_controllers(models, clean, augmented, p, rng, device, metrics)
    our_controllers(models, data, p, rng, device, metrics)
    reconstructors(models, data, augmented, p, rng, device, metrics)
    metrics["anchor_dependence_volts"] = anchor_dependence(metrics)
    metrics["training_time_s"] = training_times(Path(args.reports))
    atomic.write_json(args.out, metrics)
    log.info("%s", json.dumps({k: v for k, v in metrics.items() if "mae_volts" in k or "reconstructor" in k}))


if __name__ == "__main__":
    main()
