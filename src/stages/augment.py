"""Stage `augment`: ×factor rotated/translated copies of the base pairs, ranges measured on the chain.

    python -m src.stages.augment --section augment --base data/learning/base.npz \
        --poses data/capture/poses --out data/learning/augmented.npz --report reports/learning/augment.json

The same code with `factor: 1` writes the no-augmentation set of the ablation. With
`rotation_deg: auto` / `translate_frac: auto` the ranges are chosen from the measured tilt and
offset of modules in chain patches (modules 2..N of the N ≥ 2 pose captures, true boxes); the
measured and the chosen ranges both go into the report.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

import numpy as np
from tqdm import tqdm

from src.config import load_params
from src.data import atomic
from src.data.capture import read_manifest
from src.learning.augment import augment, choose_ranges, geometry_stats
from src.learning.maskset import load_maskset, save_maskset
from src.perception.extractor import PatchConfig, crop_maps, extract_patches
from src.perception.pipeline import gt_module_boxes
from src.rig import labels as L

log = logging.getLogger("augment")


def chain_module_unions(poses: Path, patch: PatchConfig) -> dict[int, list[np.ndarray]]:
    """Per chain position (0 = top), each module's muscle-union mask in its patch, from ground truth."""
    by_position: dict[int, list[np.ndarray]] = {}
    for rec in tqdm([r for r in read_manifest(poses) if r["n_modules"] > 1], desc="measure chain", unit="img"):
        labels = atomic.read_png(poses / "labels" / rec["file"], rgb=False)
        modules, boxes = gt_module_boxes(labels)
        _, windows = extract_patches(np.zeros(labels.shape + (3,), np.uint8), boxes, patch, background=(0, 0, 0))
        for pos, (m, lab) in enumerate(zip(modules, crop_maps(labels, windows, patch.size), strict=True)):
            by_position.setdefault(pos, []).append(L.module_mask(lab, m))
    return by_position


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--section", default="augment")
    ap.add_argument("--base", default="data/learning/base.npz")
    ap.add_argument("--poses", default="data/capture/poses")
    ap.add_argument("--out", required=True)
    ap.add_argument("--report", required=True)
    ap.add_argument("--params", default="params.yaml")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    p = load_params(args.section, args.params)
    base = load_maskset(args.base)
    if len(base) == 0:
        raise SystemExit(f"augment: {args.base} holds no pairs (perception formed no masks; see its report)")
    factor = int(p["factor"])
    report: dict = {"factor": factor, "base_pairs": len(base)}
    rotation, translate = p["rotation_deg"], p["translate_frac"]
    if factor > 1 and "auto" in (rotation, translate):
        unions = chain_module_unions(Path(args.poses), PatchConfig.from_dict(base.meta["patch"]))
        downstream = [u for pos, us in unions.items() if pos >= 1 for u in us]
        single = geometry_stats([m.any(0) for m in base.masks])
        measured = geometry_stats(downstream)
        chosen = choose_ranges(measured, single)
        report["measured"] = {"single_module_grid": single, "chain_modules_2_to_N": measured,
                              "by_chain_position": {str(pos + 1): geometry_stats(us)["tilt_deg"]
                                                    for pos, us in sorted(unions.items())}}
        report["chosen_from_measurement"] = chosen
        rotation = chosen["rotation_deg"] if rotation == "auto" else rotation
        translate = chosen["translate_frac"] if translate == "auto" else translate
    if factor == 1:
        rotation, translate = 0.0, 0.0
    report["used"] = {"rotation_deg": float(rotation), "translate_frac": float(translate), "scale": p.get("scale")}
    out = augment(base, factor, float(rotation), float(translate), p.get("scale"), int(p["seed"]))
    save_maskset(args.out, out)
    report["pairs"] = len(out)
    report["bytes_on_disk"] = Path(args.out).stat().st_size
    atomic.write_json(args.report, report)
    log.info("%s", json.dumps(report.get("used")) + f" -> {len(out)} pairs, {report['bytes_on_disk'] / 1e6:.1f} MB")


if __name__ == "__main__":
    main()
