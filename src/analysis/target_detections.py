"""Does the module segmenter find every module of every target an experiment will show it?

    python -m src.analysis.target_detections                      # exp=structural, models/module_segmenter.pt
    python -m src.analysis.target_detections --exp payload --models models --out reports/analysis/targets.json

A target whose modules are not all found fails every variant's run before the first step ("target image: 3
modules detected, the robot has 4"). This renders each target exactly as the experiment does (its posture, its
noise streams, the experiment's frame averaging), runs the module segmenter with the run-time choices of
params.yaml `perception` (threshold, fill floor, at most N kept), and reports per target: modules kept against
N, the best raw proposal scores, and each module's visible area in the sim's label map (a module seen end-on
shows a fraction of the area of one facing the camera, which is where the misses are).
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np


def target_detections(overrides: list[str], models_dir: str | Path) -> list[dict]:
    """One row per (N, posture) target of the composed experiment."""
    import torch

    from src.control.variants import learned_perception_choices
    from src.experiments.config import compose_config
    from src.experiments.runner import plan_targets, target_seed
    from src.experiments.targets import capture_target
    from src.perception.pipeline import ModuleDetector
    from src.perception.segmenter import default_device
    from src.perception.train import predict
    from src.rig import labels as L
    from src.rig import make_rig

    cfg = compose_config(overrides)
    if cfg["rig"]["kind"] != "sim":
        raise ValueError(f"rig={cfg['rig']['kind']}: the targets are rendered on the sim (rig=sim)")
    ckpt = Path(models_dir) / "module_segmenter.pt"
    if not ckpt.is_file():
        raise FileNotFoundError(f"{ckpt}: module segmenter checkpoint not found (run `dvc repro module_segmenter`)")
    choices = learned_perception_choices()
    detector = ModuleDetector(ckpt, default_device(), choices["module_score_thresh"], choices["module_fill_floor"])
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
            boxes, _ = detector.detect(target.frame.image, keep=n)
            rows.append({"n_modules": n, "posture": posture, "kept": len(boxes),
                         "scores": [round(float(s), 3) for s in np.sort(raw["scores"])[::-1][:n + 2]],
                         "module_px": [int(L.module_mask(target.frame.labels, m).sum()) for m in range(n)]})
    finally:
        for rig in rigs.values():
            rig.close()
    return rows


def table(rows: list[dict]) -> str:
    lines = ["| N | posture | modules kept | best proposal scores | visible module area, px (top → tip) |",
             "|---|---|---|---|---|"]
    for r in rows:
        kept = f"{r['kept']}" + ("" if r["kept"] == r["n_modules"] else f" of {r['n_modules']} (**missed**)")
        lines.append(f"| {r['n_modules']} | {r['posture']} | {kept} | {' · '.join(f'{s:.2f}' for s in r['scores'])}"
                     f" | {' · '.join(str(a) for a in r['module_px'])} |")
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
    missed = [r for r in rows if r["kept"] != r["n_modules"]]
    print(f"\n{len(rows) - len(missed)} of {len(rows)} targets: every module found")
    if args.out:
        from src.data.atomic import write_text

        args.out.parent.mkdir(parents=True, exist_ok=True)
        write_text(args.out, json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
