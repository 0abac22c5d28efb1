"""Stage `mask_dataset`: every single-module grid image → one (L/C/R mask, voltage) pair.

    python -m src.stages.mask_dataset --grid data/capture/grid --models models \
        --out data/learning/base.npz --report reports/learning/mask_dataset.json
    python -m src.stages.mask_dataset --section mask_dataset_ours --grid data/capture/grid \
        data/capture_tilted/grid ...   # level and tilted-base samples in one set

Masks come from the learned perception chain (module segmenter → extractor → actuator segmenter),
the same chain the controller sees at run time; `source: oracle` uses ground truth instead (sim).
`frame` says which patch frame the masks are drawn in (src/perception/frames.py): `box` (the
paper's, the default) or `canonical` (ours); the set's meta records it with the image height.
A grid captured with passive neighbours (`capture_context`) gives the pair of its driven module. A sample
whose masks cannot be formed (not every module of the image found, or a muscle of the pair's module not
found) is left out and listed by id in the report — never dropped silently.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from src.config import load_params, load_perception_chain
from src.data import atomic
from src.data.capture import capture_sources, pair_module, read_manifest
from src.learning.maskset import MaskSet, save_maskset
from src.perception.actuator_masks import channel_names
from src.perception.extractor import PatchConfig
from src.perception.frames import FrameConfig
from src.perception.pipeline import LearnedPerception, OraclePerception
from src.perception.segmenter import ran_on

log = logging.getLogger("mask_dataset")


def build(grids: list[Path], models: Path, source: str, patches: dict, frame: dict | None = None,
          module_score_thresh: float | None = None) -> tuple[MaskSet, dict]:
    """Pairs from every grid image; samples of one grid voltage (same id, e.g. level and tilted) share a base,
    so a train/val split never puts them on both sides. `module_score_thresh`: the learned module detector's
    run-time threshold (params `perception`), so chain images are counted as the controller will count them."""
    sources = capture_sources(grids)
    records = [(d, prefix, rec) for d, prefix in sources for rec in read_manifest(d)]
    if not records:
        raise FileNotFoundError(f"{grids[0]}: no grid captures (manifest.jsonl missing or empty)")
    if source == "learned":
        perception = LearnedPerception(models / "module_segmenter.pt", models / "actuator_segmenter.pt",
                                       module_score_thresh=module_score_thresh)
        patch = perception.patch
    elif source == "oracle":
        patch = PatchConfig.from_dict(patches)
        perception = OraclePerception(patch)
    else:
        raise ValueError(f"mask_dataset.source must be 'learned' or 'oracle', got {source!r}")
    frame_cfg = FrameConfig.from_dict(frame)
    if frame_cfg.kind != "box":  # the fixed scale is a fraction of this camera's image height
        height = atomic.read_png(records[0][0] / records[0][2]["file"]).shape[0]
        frame_cfg = FrameConfig.from_dict({**frame_cfg.as_dict(), "image_height": int(height)})
    masks, volts, base, ids, unformed = [], [], [], [], []
    base_of: dict[str, int] = {}
    for grid, prefix, rec in tqdm(records, desc="mask dataset", unit="img"):
        sample_id = prefix + rec["id"]
        i = base_of.setdefault(rec["id"], len(base_of))
        image = atomic.read_png(grid / rec["file"])
        if source == "oracle":
            obs = perception.observe(image, atomic.read_png(grid / "labels" / rec["file"], rgb=False), frame_cfg)
        else:
            obs = perception.observe(image, frame_cfg)
        n, m = int(rec["n_modules"]), pair_module(rec)
        if obs.n_modules != n or not obs.found[m].all():
            why = f"{obs.n_modules} modules detected" + (f" of {n}" if n != 1 else "") if obs.n_modules != n else \
                f"missing {channel_names(obs.found[m])}"
            unformed.append({"id": sample_id, "why": why})
            continue
        masks.append(obs.masks[m])
        volts.append(rec["volts"][m])
        base.append(i)
        ids.append(sample_id)
    meta = {"patch": patch.as_dict(), "v_max": 5.0, "source": source, "augmentation": None}
    if frame_cfg.kind != "box":  # no key: the paper's box frame
        meta["frame"] = frame_cfg.as_dict()
    maskset = MaskSet(np.array(masks, bool).reshape(-1, 3, patch.size, patch.size), np.array(volts, np.float32),
                      np.array(base), ids, meta)
    report = {"samples": len(records), "pairs": len(maskset), "unformed": len(unformed), "unformed_ids": unformed,
              "source": source, "patch": patch.as_dict(), "frame": frame_cfg.as_dict()}
    return maskset, report


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--section", default="mask_dataset", help="params.yaml section (mask_dataset, mask_dataset_ours)")
    ap.add_argument("--grid", nargs="+", default=["data/capture/grid"],
                    help="grid capture directories (or parents of several, e.g. data/capture_tilted/grid)")
    ap.add_argument("--models", default="models")
    ap.add_argument("--out", default="data/learning/base.npz")
    ap.add_argument("--report", default="reports/learning/mask_dataset.json")
    ap.add_argument("--params", default="params.yaml")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    torch.set_flush_denormal(True)
    started = time.perf_counter()
    p = load_params(args.section, args.params)
    chain = load_perception_chain()
    maskset, report = build([Path(g) for g in args.grid], Path(args.models), p["source"], chain["patches"],
                            p.get("frame"), float(chain["module_score_thresh"]))
    save_maskset(args.out, maskset)
    atomic.write_json(args.report, report | ran_on(started))
    log.info("%d pairs from %d grid images; %d unformed", report["pairs"], report["samples"], report["unformed"])
    print(json.dumps({k: v for k, v in report.items() if k != "unformed_ids"}))


if __name__ == "__main__":
    main()
