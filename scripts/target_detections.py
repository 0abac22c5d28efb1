"""Does the module segmenter find every module of every target an experiment will show it?

    python -m scripts.target_detections                      # exp=structural, models/module_segmenter.pt
    python -m scripts.target_detections --exp payload --models models --out reports/analysis/targets.json

A target whose modules are not all found fails every variant's run before the first step ("target image: 3
modules detected, the robot has 4"). This renders each target exactly as the experiment does (its posture, its
noise streams, the experiment's frame averaging), runs the module segmenter with the run-time choices of
conf/perception_chain.yaml (threshold, fill and chain floors, at most N kept), and reports per target: modules
kept against N, the best raw proposal scores, each module's visible area in the sim's label map (a module seen
end-on shows a fraction of the area of one facing the camera, which is where the misses are) and the mask IoU of
the kept detection matched to it, against the outline the segmenter was trained on (the convex hull of the module's
muscles). A count of N kept is not N found: a foreshortened tip module can be "found" as a second box over its
neighbour, so a module counts as found only when a detection of its own covers it at IoU >= 0.5.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np

FOUND_IOU = 0.5  # a kept detection covers a true module when their masks overlap this much


def target_detections(overrides: list[str], models_dir: str | Path) -> list[dict]:
    """One row per (N, posture) target of the composed experiment."""
    import torch

    from src.config import load_perception_chain
    from src.control.variants import learned_perception_choices
    from src.core import labels as L
    from src.experiments.config import compose_config
    from src.experiments.plan import plan_targets, target_seed
    from src.experiments.targets import capture_target
    from src.perception.pipeline import ModuleDetector
    from src.perception.segmenter import default_device
    from src.perception.train import predict
    from src.rig import make_rig

    cfg = compose_config(overrides)
    if cfg["rig"]["kind"] != "sim":
        raise ValueError(f"rig={cfg['rig']['kind']}: the targets are rendered on the sim (rig=sim)")
    ckpt = Path(models_dir) / "module_segmenter.pt"
    if not ckpt.is_file():
        raise FileNotFoundError(f"{ckpt}: module segmenter checkpoint not found (run `dvc repro module_segmenter`)")
    choices = learned_perception_choices(load_perception_chain())
    detector = ModuleDetector(ckpt, default_device(), choices["module_score_thresh"], choices["module_fill_floor"],
                              choices["module_chain_floor"])
    rows, rigs = [], {}
    rig_cfg = {**cfg["rig"], "frames_per_capture": cfg["frames_per_capture"]}
    try:
        # the same plan and noise streams as the experiment's nominal target captures
        for index, (n, posture, volts, _) in enumerate(plan_targets(cfg, {})):
            if n not in rigs:
                rigs[n] = make_rig(rig_cfg, n)
            target = capture_target(rigs[n], posture, volts, target_seed(cfg["seed"], n, index))
            with torch.inference_mode():
                raw = predict(detector.model, [target.frame.image], detector.device)[0]
            boxes, masks = detector.detect(target.frame.image, keep=n)
            truth = [module_outline(target.frame.labels, m) for m in range(n)]
            rows.append({"n_modules": n, "posture": posture, "kept": len(boxes),
                         "scores": [round(float(s), 3) for s in np.sort(raw["scores"])[::-1][:n + 2]],
                         "module_px": [int(L.module_mask(target.frame.labels, m).sum()) for m in range(n)],
                         "module_iou": [round(v, 3) for v in match_modules(masks, truth)]})
    finally:
        for rig in rigs.values():
            rig.close()
    return rows


def module_outline(labels: np.ndarray, module: int) -> np.ndarray:
    """What the module segmenter was trained to mask: the filled convex hull of the module's muscles (the
    polygon its LabelMe annotation holds)."""
    import cv2

    from src.core import labels as L
    from src.data.labelme import hull_polygon

    mask = np.zeros(labels.shape, np.uint8)
    hull = hull_polygon(L.module_mask(labels, module))
    if hull is not None:
        cv2.fillPoly(mask, [np.round(np.array(hull)).astype(np.int32)], 1)
    return mask.astype(bool)


def match_modules(detections: np.ndarray, truth: list[np.ndarray]) -> list[float]:
    """Mask IoU of each true module with the detection matched to it, greedily by IoU, one detection per module
    (0.0 where none is left that overlaps it)."""
    iou = np.zeros((len(truth), len(detections)))
    for i, t in enumerate(truth):
        for j, d in enumerate(detections):
            union = np.logical_or(t, d).sum()
            iou[i, j] = np.logical_and(t, d).sum() / union if union else 0.0
    best = [0.0] * len(truth)
    while iou.size and iou.max() > 0:
        i, j = np.unravel_index(np.argmax(iou), iou.shape)
        best[i] = float(iou[i, j])
        iou[i, :], iou[:, j] = -1.0, -1.0
    return best


def found(row: dict, min_iou: float = FOUND_IOU) -> int:
    return sum(v >= min_iou for v in row["module_iou"])


def table(rows: list[dict]) -> str:
    lines = ["| N | posture | modules kept | found (IoU ≥ 0.5) | best proposal scores | visible module area, px "
             "(top → tip) | mask IoU (top → tip) |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        n = r["n_modules"]
        kept = f"{r['kept']}" + ("" if r["kept"] == n else f" of {n} (**missed**)")
        hit = f"{found(r)}" + ("" if found(r) == n else f" of {n} (**missed**)")
        lines.append(f"| {n} | {r['posture']} | {kept} | {hit} | {' · '.join(f'{s:.2f}' for s in r['scores'])}"
                     f" | {' · '.join(str(a) for a in r['module_px'])}"
                     f" | {' · '.join(f'{v:.2f}' for v in r['module_iou'])} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--exp", default="structural", help="conf/exp/<name>.yaml whose targets are checked")
    ap.add_argument("--models", default="models", help="folder holding module_segmenter.pt")
    ap.add_argument("--out", type=Path, default=None, help="also write the rows as JSON here")
    ap.add_argument("overrides", nargs="*", help="further config overrides, e.g. exp.module_counts=[5]")
    args = ap.parse_args(argv)
    os.environ.setdefault("MUJOCO_GL", "egl")
    rows = target_detections([f"exp={args.exp}", *args.overrides], args.models)
    print(table(rows))
    missed = [r for r in rows if found(r) != r["n_modules"]]
    print(f"\n{len(rows) - len(missed)} of {len(rows)} targets: every module found (a detection of its own at "
          f"mask IoU >= {FOUND_IOU})")
    if args.out:
        from src.data.atomic import write_text

        args.out.parent.mkdir(parents=True, exist_ok=True)
        write_text(args.out, json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
