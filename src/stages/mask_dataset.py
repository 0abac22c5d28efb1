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
from src.core.workers import ordered_map, threads_per_worker, worker_count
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
    run-time threshold (params `perception`), so chain images are counted as the controller will count them.
    The images are perceived in worker processes on a CPU (`src/core/workers.py`), in order."""
    sources = capture_sources(grids)
    records = [(d, prefix, rec) for d, prefix in sources for rec in read_manifest(d)]
    if not records:
        raise FileNotFoundError(f"{grids[0]}: no grid captures (manifest.jsonl missing or empty)")
    if source not in ("learned", "oracle"):
        raise ValueError(f"mask_dataset.source must be 'learned' or 'oracle', got {source!r}")
    frame_cfg = FrameConfig.from_dict(frame)
    if frame_cfg.kind != "box":  # the fixed scale is a fraction of this camera's image height
        height = atomic.read_png(records[0][0] / records[0][2]["file"]).shape[0]
        frame_cfg = FrameConfig.from_dict({**frame_cfg.as_dict(), "image_height": int(height)})
    perception, patch = _chain(source, models, patches, module_score_thresh)
    workers = 1 if torch.cuda.is_available() else worker_count(len(records) // MIN_IMAGES_PER_WORKER)
    items = [(grid / rec["file"], int(rec["n_modules"]), pair_module(rec)) for grid, _, rec in records]
    chain = (source, models, patches, module_score_thresh, frame_cfg, workers, perception if workers == 1 else None)
    seen = tqdm(ordered_map(_observe_pair, items, workers, _chain_state, *chain), desc="mask dataset", unit="img",
                total=len(items))
    masks, volts, base, ids, unformed = [], [], [], [], []
    base_of: dict[str, int] = {}
    for (_, prefix, rec), (mask, why) in zip(records, seen, strict=True):
        sample_id = prefix + rec["id"]
        i = base_of.setdefault(rec["id"], len(base_of))
        if mask is None:
            unformed.append({"id": sample_id, "why": why})
            continue
        masks.append(mask)
        volts.append(rec["volts"][pair_module(rec)])
        base.append(i)
        ids.append(sample_id)
    meta = {"patch": patch.as_dict(), "v_max": 5.0, "source": source, "augmentation": None}
    if frame_cfg.kind != "box":  # no key: the paper's box frame
        meta["frame"] = frame_cfg.as_dict()
    maskset = MaskSet(np.array(masks, bool).reshape(-1, 3, patch.size, patch.size), np.array(volts, np.float32),
                      np.array(base), ids, meta)
    report = {"samples": len(records), "pairs": len(maskset), "unformed": len(unformed), "unformed_ids": unformed,
              "source": source, "patch": patch.as_dict(), "frame": frame_cfg.as_dict(), "workers": workers}
    return maskset, report


MIN_IMAGES_PER_WORKER = 50  # below this a worker process costs more to start (two models to load) than it saves


def _chain(source: str, models: Path, patches: dict, module_score_thresh: float | None
           ) -> tuple[LearnedPerception | OraclePerception, PatchConfig]:
    if source == "learned":
        perception = LearnedPerception(models / "module_segmenter.pt", models / "actuator_segmenter.pt",
                                       module_score_thresh=module_score_thresh)
        return perception, perception.patch
    patch = PatchConfig.from_dict(patches)
    return OraclePerception(patch), patch


def _chain_state(source: str, models: Path, patches: dict, module_score_thresh: float | None, frame: FrameConfig,
                 workers: int, perception: LearnedPerception | OraclePerception | None) -> tuple:
    """(source, perception chain, frame) for `_observe_pair`. `perception`: the chain already loaded in this process
    (one worker); None: load it here."""
    if perception is None:
        torch.set_num_threads(threads_per_worker(workers))
        torch.set_flush_denormal(True)
        perception = _chain(source, models, patches, module_score_thresh)[0]
    return source, perception, frame


def _observe_pair(state: tuple, item: tuple[Path, int, int]) -> tuple[np.ndarray | None, str]:
    """(the pair module's L/C/R masks, "") of one grid image, or (None, why not)."""
    (source, perception, frame), (path, n, m) = state, item
    image = atomic.read_png(path)
    if source == "oracle":
        obs = perception.observe(image, atomic.read_png(path.parent / "labels" / path.name, rgb=False), frame)
    else:
        obs = perception.observe(image, frame)
    if obs.n_modules != n:
        return None, f"{obs.n_modules} modules detected" + (f" of {n}" if n != 1 else "")
    if not obs.found[m].all():
        return None, f"missing {channel_names(obs.found[m])}"
    return obs.masks[m], ""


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
