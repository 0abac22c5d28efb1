"""Stage `side_channel`: adds the side camera's module silhouette to every pair of a mask set (ours_2view).

    python -m src.stages.side_channel --base data/learning/base_ours.npz --side data/capture_side/grid \
        data/capture_tilted/side --models models --out data/learning/base_2view.npz \
        --report reports/learning/side_channel.json

For each pair, the same grid sample seen by the side camera (`capture_side`) goes through the side
module segmenter (`source: oracle`: its label map); the module's instance mask, drawn in the same
canonical frame as the front masks, becomes a 4th channel after L, C, R. Depth bending, which the
front view barely shows, is in the side view's image plane. A sample whose side view does not show
exactly one module is left out and listed in the report.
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
from src.learning.maskset import MaskSet, load_maskset, save_maskset
from src.perception.frames import FrameConfig, silhouettes
from src.perception.pipeline import ModuleDetector, gt_module_masks
from src.perception.segmenter import default_device, ran_on

log = logging.getLogger("side_channel")


def add_side_channel(base: MaskSet, side_dirs: list[Path], source: str, models: Path,
                     module_score_thresh: float | None = None) -> tuple[MaskSet, dict]:
    """`side_dirs`: side captures whose ids (prefixed by their subdirectory, as `mask_dataset` names them)
    cover every pair of `base`. `module_score_thresh`: the side detector's run-time threshold."""
    if "frame" not in base.meta:
        raise ValueError("side_channel: the base set has no canonical frame (use the mask_dataset_ours set)")
    records = {prefix + r["id"]: (d, r) for d, prefix in capture_sources(side_dirs) for r in read_manifest(d)}
    missing = [i for i in base.ids if i not in records]
    if missing:
        raise FileNotFoundError(f"{', '.join(map(str, side_dirs))}: no side capture for {len(missing)} samples, "
                                f"e.g. {missing[:3]} (run the capture_side / capture_tilted stages)")
    if source not in ("learned", "oracle"):
        raise ValueError(f"side_channel.source must be 'learned' or 'oracle', got {source!r}")
    device = default_device()
    workers = 1 if device.type == "cuda" else worker_count(len(base) // MIN_IMAGES_PER_WORKER)
    seen = ordered_map(_side_silhouette, [records[sid] for sid in base.ids], workers, _detector_state, source, models,
                       module_score_thresh, workers, device, base.meta["frame"], base.size)
    frame: FrameConfig | None = None
    keep, channel, unformed = [], [], []
    for i, (sid, (count, silhouette, side_frame)) in enumerate(zip(base.ids, tqdm(seen, desc="side channel", unit="img",
                                                                                   total=len(base.ids)), strict=True)):
        n = int(records[sid][1]["n_modules"])
        if silhouette is None:
            unformed.append({"id": sid, "why": f"{count} modules in the side view" + (f" of {n}" if n != 1 else "")})
            continue
        frame = frame or side_frame
        keep.append(i)
        channel.append(silhouette)
    keep = np.array(keep, int)
    masks = np.concatenate([base.masks[keep], np.array(channel, bool).reshape(len(keep), 1, base.size, base.size)], 1)
    meta = {**base.meta, "views": ["front", "side"], "side_frame": frame.as_dict() if frame else None,
            "side_source": source}
    out = MaskSet(masks, base.volts[keep], base.base[keep], [base.ids[i] for i in keep], meta)
    return out, {"samples": len(base), "pairs": len(out), "unformed": len(unformed), "unformed_ids": unformed,
                 "source": source, "workers": workers}


MIN_IMAGES_PER_WORKER = 50  # below this a worker process costs more to start than it saves


def _detector_state(source: str, models: Path, module_score_thresh: float | None, workers: int,
                    device: torch.device, front_frame: dict, size: int) -> tuple:
    """(the side module detector or None for oracle, the base set's frame, patch size) for `_side_silhouette`."""
    detector = None
    if source == "learned":
        if workers > 1:
            torch.set_num_threads(threads_per_worker(workers))
            torch.set_flush_denormal(True)
        detector = ModuleDetector(models / "module_segmenter_side.pt", device, module_score_thresh)
    return detector, front_frame, size


def _side_silhouette(state: tuple, item: tuple[Path, dict]) -> tuple[int, np.ndarray | None, FrameConfig | None]:
    """(modules in the side view, the pair module's silhouette or None, the side frame) of one side image."""
    (detector, front_frame, size), (side_dir, rec) = state, item
    image = atomic.read_png(side_dir / rec["file"])
    n, m = int(rec["n_modules"]), pair_module(rec)
    if detector is not None:  # learned; the front view sets the count at run time, so only the best n are kept
        own = detector.detect(image, keep=n)[1]
    else:
        own = gt_module_masks(atomic.read_png(side_dir / "labels" / rec["file"], rgb=False))
    if len(own) != n:
        return len(own), None, None
    frame = FrameConfig.from_dict({**front_frame, "image_height": int(own.shape[1])})
    return n, silhouettes(own, frame, size, image)[m], frame


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--base", default="data/learning/base_ours.npz")
    ap.add_argument("--side", nargs="+", default=["data/capture_side/grid"],
                    help="side captures (or parents of several, e.g. data/capture_tilted/side)")
    ap.add_argument("--models", default="models")
    ap.add_argument("--out", default="data/learning/base_2view.npz")
    ap.add_argument("--report", default="reports/learning/side_channel.json")
    ap.add_argument("--params", default="params.yaml")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    torch.set_flush_denormal(True)
    started = time.perf_counter()
    p = load_params("side_channel", args.params)
    side_dirs = [Path(d) for d in args.side]
    out, report = add_side_channel(load_maskset(args.base), side_dirs, p["source"], Path(args.models),
                                   float(load_perception_chain()["module_score_thresh"]))
    save_maskset(args.out, out)
    atomic.write_json(args.report, report | ran_on(started))
    print(json.dumps({k: v for k, v in report.items() if k != "unformed_ids"}))


if __name__ == "__main__":
    main()
