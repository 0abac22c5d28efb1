"""Stage `augment`: ×factor rotated/translated copies of the base pairs, ranges measured on the chain.

    python -m src.stages.augment --section augment --base data/learning/base.npz \
        --poses data/capture/poses --out data/learning/augmented.npz --report reports/learning/augment.json

The same code with `factor: 1` writes the no-augmentation set of the ablation; `captures` keeps only
the pairs of those captures (`level`: the level grid; `pitch_*`, `context_pitch_*`: tilted bases,
passive neighbours). With
`rotation_deg: auto` / `translate_frac: auto` the ranges are chosen from the measured tilt and
offset of modules in chain patches (modules 2..N of the N ≥ 2 pose captures, true boxes); the
measured and the chosen ranges both go into the report. A canonical-frame set (ours) is measured in
its own frame: the rotation then covers the error of the fitted base line against the true plate
line — with the learned module segmenter's masks when `--module-segmenter` is given, as at run time —
and `scale: auto` the apparent size change of chain modules (depth) against single ones.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from src.config import load_params, load_perception_chain
from src.core import labels as L
from src.data import atomic
from src.data.capture import read_manifest
from src.learning.augment import (
    augment,
    choose_ranges,
    choose_ranges_canonical,
    geometry_stats,
    select_captures,
    summarize,
)
from src.learning.maskset import load_maskset, save_maskset
from src.perception.extractor import PatchConfig, crop_maps, extract_patches
from src.perception.frames import FrameConfig, module_bases, principal_angle, warp_maps
from src.perception.pipeline import ModuleDetector, gt_module_boxes
from src.perception.segmenter import default_device, ran_on

log = logging.getLogger("augment")


def chain_module_unions(poses: Path, patch: PatchConfig, frame: FrameConfig | None = None,
                        detector: ModuleDetector | None = None
                        ) -> tuple[dict[int, list[np.ndarray]], list[float], dict]:
    """Per chain position (0 = top), each module's muscle-union mask in its patch (box windows, or the
    canonical frame), from ground truth; and, canonical, the base-line errors (degrees) against the
    true plate lines of modules 2..N, with `detector`'s module masks where given and counting right
    (ground truth's elsewhere; the counts say how often)."""
    by_position: dict[int, list[np.ndarray]] = {}
    angle_errors: list[float] = []
    counts = {"learned": 0, "miscounted, ground truth used": 0}
    canonical = frame is not None and frame.kind == "canonical"
    for rec in tqdm([r for r in read_manifest(poses) if r["n_modules"] > 1], desc="measure chain", unit="img"):
        labels = atomic.read_png(poses / "labels" / rec["file"], rgb=False)
        modules, boxes = gt_module_boxes(labels)
        if canonical:
            image = atomic.read_png(poses / rec["file"])
            own = np.stack([L.module_mask(labels, m) for m in modules])
            cut = warp_maps(labels, own, frame, patch.size, image)
            fitted = own
            if detector is not None:
                learned = detector.detect(image)[1]
                if len(learned) == len(own):
                    fitted, counts["learned"] = learned, counts["learned"] + 1
                else:
                    counts["miscounted, ground truth used"] += 1
            _, angles = module_bases(fitted, frame.band_frac * frame.window_frac * labels.shape[0], image,
                                     frame.plate_dark_frac)
            for i in range(1, len(modules)):
                ys, xs = np.nonzero(labels == L.PLATE + modules[i - 1])
                if len(xs) >= 10:
                    angle_errors.append(float(np.degrees(angles[i] - principal_angle(ys, xs))))
        else:
            _, windows = extract_patches(np.zeros(labels.shape + (3,), np.uint8), boxes, patch, background=(0, 0, 0))
            cut = crop_maps(labels, windows, patch.size)
        for pos, (m, lab) in enumerate(zip(modules, cut, strict=True)):
            by_position.setdefault(pos, []).append(L.module_mask(lab, m))
    return by_position, angle_errors, counts


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--section", default="augment")
    ap.add_argument("--base", default="data/learning/base.npz")
    ap.add_argument("--poses", default="data/capture/poses")
    ap.add_argument("--out", required=True)
    ap.add_argument("--report", required=True)
    ap.add_argument("--module-segmenter", default=None, help="measure canonical base lines with this checkpoint")
    ap.add_argument("--params", default="params.yaml")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    started = time.perf_counter()
    p = load_params(args.section, args.params)
    base = load_maskset(args.base)
    if len(base) == 0:
        raise SystemExit(f"augment: {args.base} holds no pairs (perception formed no masks; see its report)")
    factor = int(p["factor"])
    report: dict = {"factor": factor, "base_pairs": len(base)}
    if p.get("captures") is not None:  # only the pairs of these captures (e.g. the level grid)
        base = select_captures(base, list(p["captures"]))
        report |= {"captures": list(p["captures"]), "selected_pairs": len(base)}
    rotation, translate, scale = p["rotation_deg"], p["translate_frac"], p.get("scale")
    frame = FrameConfig.from_dict(base.meta.get("frame"))
    if factor > 1 and "auto" in (rotation, translate, scale):
        detector = ModuleDetector(args.module_segmenter, default_device(),
                                  load_perception_chain()["module_score_thresh"]) \
            if args.module_segmenter and frame.kind == "canonical" else None
        unions, angle_errors, mask_counts = chain_module_unions(
            Path(args.poses), PatchConfig.from_dict(base.meta["patch"]), frame, detector)
        downstream = [u for pos, us in unions.items() if pos >= 1 for u in us]
        single = geometry_stats([m[:3].any(0) for m in base.masks])  # L/C/R only (a 2-view set has a 4th)
        measured = geometry_stats(downstream)
        report["measured"] = {"frame": frame.kind, "single_module_grid": single, "chain_modules_2_to_N": measured,
                              "by_chain_position": {str(pos + 1): geometry_stats(us)["tilt_deg"]
                                                    for pos, us in sorted(unions.items())}}
        if frame.kind == "canonical":
            report["measured"]["base_line_error_deg"] = summarize(angle_errors)
            report["measured"]["base_line_masks"] = mask_counts if detector is not None else "ground truth"
            chosen = choose_ranges_canonical(measured, single, summarize(angle_errors))
        else:
            chosen = choose_ranges(measured, single)
        report["chosen_from_measurement"] = chosen
        rotation = chosen["rotation_deg"] if rotation == "auto" else rotation
        translate = chosen["translate_frac"] if translate == "auto" else translate
        scale = chosen.get("scale") if scale == "auto" else scale
    if factor == 1:
        rotation, translate, scale = 0.0, 0.0, None
    report["used"] = {"rotation_deg": float(rotation), "translate_frac": float(translate), "scale": scale}
    out = augment(base, factor, float(rotation), float(translate), scale, int(p["seed"]))
    save_maskset(args.out, out)
    report["pairs"] = len(out)
    report["bytes_on_disk"] = Path(args.out).stat().st_size
    atomic.write_json(args.report, report | ran_on(started))
    log.info("%s", json.dumps(report.get("used")) + f" -> {len(out)} pairs, {report['bytes_on_disk'] / 1e6:.1f} MB")


if __name__ == "__main__":
    main()
