"""How much a single module's canonical masks change per voltage step, in ground truth and as perceived.

    python -m scripts.mask_resolution                     # sim, oracle + learned masks, 0.5 V steps
    python -m scripts.mask_resolution --out reports/analysis/mask_resolution.json \
        --figure reports/analysis/mask_resolution.png

One module on the sim rig is swept along three voltage lines: `common` (left and right together: it
bends toward the camera), `left` (left alone: a bend in the image plane) and `center` (center alone: it
bends away from the camera). At every step the masks `ours` sees (canonical frame, the experiments'
16-frame capture) are compared with the previous step's, in pixels that differ: from the sim's labels
(`oracle`, what the view can show at all) and from the learned segmenters (`learned`, when the models
exist). `learned_repeat` is the learned masks' change between two captures of the same voltages that
differ only in sensor noise. A controller that reads masks cannot tell apart two voltages whose masks
differ by less than what perception changes on its own.
"""

from __future__ import annotations

import argparse
import json
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np

from src.config import ROOT, load_params, load_perception_chain, load_rig_config

LINES: dict[str, Callable[[float], tuple[float, float, float]]] = {
    "common": lambda a: (a, 0.0, a),
    "left": lambda a: (a, 0.0, 0.0),
    "center": lambda a: (0.0, a, 0.0),
}


def mask_change(a: np.ndarray, b: np.ndarray) -> int:
    """Pixels (over the three muscle masks) set in one mask set and not the other."""
    return int(np.count_nonzero(a.astype(bool) != b.astype(bool)))


def sweep(step_v: float, frames: int, models: Path | None, seed: int = 0, figure: Path | None = None) -> dict:
    """Masks along every line, 0 V to the rig's V_max; returns per-line voltages and the mask change at each step.
    `figure`: a PNG of each line's middle two voltages, one row each: the patch, ground-truth and learned masks."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from src.perception.frames import FrameConfig
    from src.perception.pipeline import LearnedPerception, OraclePerception
    from src.rig.sim import SimRig

    rig_cfg = {**load_rig_config("sim"), "frames_per_capture": frames}
    frame_params = load_params("mask_dataset_ours", ROOT / "params.yaml")["frame"]
    learned = None
    if models is not None:
        thresh = float(load_perception_chain()["module_score_thresh"])
        learned = LearnedPerception(models / "module_segmenter.pt", models / "actuator_segmenter.pt",
                                    module_score_thresh=thresh)
        patch = learned.patch
    else:
        from src.perception.extractor import PatchConfig
        patch = PatchConfig.from_dict(load_perception_chain()["patches"])
    oracle = OraclePerception(patch)
    levels = np.round(np.arange(0.0, float(rig_cfg["v_max"]) + 1e-9, step_v), 6)
    result: dict = {"step_v": step_v, "frames_per_capture": frames, "lines": {}}
    rows: list[np.ndarray] = []
    with SimRig(rig_cfg, 1) as rig:
        def masks(volts: tuple, noise_seed: int) -> dict[str, np.ndarray]:
            rig.reseed(noise_seed)
            frame = rig.step([list(volts)])
            cfg = FrameConfig.from_dict({**frame_params, "image_height": int(frame.image.shape[0])})
            seen = oracle.observe(frame.image, frame.labels, cfg)
            out = {"patch": seen.patches[0], "oracle": seen.masks[0]}
            if learned is not None:
                obs = learned.observe(frame.image, cfg)
                out["learned"] = obs.masks[0] if obs.n_modules == 1 else None
            return out

        for name, line in LINES.items():
            seen = [masks(line(float(a)), seed) for a in levels]
            row: dict = {"volts": [list(line(float(a))) for a in levels]}
            for kind in ("oracle", "learned"):
                if kind not in seen[0]:
                    continue
                pairs = zip(seen[:-1], seen[1:], strict=True)
                row[kind] = [None if p[kind] is None or q[kind] is None else mask_change(p[kind], q[kind])
                             for p, q in pairs]
            if learned is not None:  # the same voltages again, another noise draw
                again = [masks(line(float(a)), seed + 1)["learned"] for a in levels]
                row["learned_repeat"] = [None if p["learned"] is None or q is None else mask_change(p["learned"], q)
                                         for p, q in zip(seen, again, strict=True)]
            result["lines"][name] = row
            rows.extend(_figure_row(s) for s in seen[len(seen) // 2:len(seen) // 2 + 2])
    if figure is not None:
        import cv2

        from src.data.atomic import write_image

        write_image(figure, cv2.resize(np.concatenate(rows, 0), None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST))
    return result


def _figure_row(seen: dict) -> np.ndarray:
    """Patch | ground-truth masks | learned masks, masks as red / green / blue = left / center / right."""
    def color(masks: np.ndarray | None) -> np.ndarray:
        return np.zeros_like(seen["patch"]) if masks is None else (np.moveaxis(masks, 0, -1) * 255).astype(np.uint8)
    cells = [seen["patch"], color(seen["oracle"])] + ([color(seen["learned"])] if "learned" in seen else [])
    return np.concatenate(cells, 1)


def _cells(values: list) -> str:
    return " | ".join("–" if c is None else str(c) for c in values)


def table(result: dict) -> str:
    """Markdown: the change per step (one row per line and kind, one column per step), then the learned masks'
    change under new sensor noise alone (one column per voltage)."""
    step = result["step_v"]
    levels = next(iter(result["lines"].values()))["volts"]
    head = ["line", "masks"] + [f"{max(a):g}→{max(b):g} V" for a, b in zip(levels[:-1], levels[1:], strict=True)]
    rows = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    repeat_head = ["line"] + [f"{max(v):g} V" for v in levels]
    repeats = ["| " + " | ".join(repeat_head) + " |", "|" + "---|" * len(repeat_head)]
    for name, row in result["lines"].items():
        for kind in ("oracle", "learned"):
            if kind in row:
                rows.append(f"| {name} | {kind} | {_cells(row[kind])} |")
        if "learned_repeat" in row:
            repeats.append(f"| {name} | {_cells(row['learned_repeat'])} |")
    out = f"Mask change (pixels) per {step:g} V step, frames per capture {result['frames_per_capture']}:\n\n" \
        + "\n".join(rows)
    if len(repeats) > 2:
        out += "\n\nLearned masks, the same voltages captured again under new sensor noise (pixels):\n\n" \
            + "\n".join(repeats)
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--step-v", type=float, default=0.5)
    ap.add_argument("--frames", type=int, default=16, help="frames averaged per capture (the experiments' 16)")
    ap.add_argument("--models", default=str(ROOT / "models"), help="segmenters; 'none' for ground truth only")
    ap.add_argument("--out", default=None, help="also write the figures to this JSON file")
    ap.add_argument("--figure", default=None, help="and the mid-line patches and masks to this PNG")
    args = ap.parse_args(argv)
    models = None if args.models == "none" else Path(args.models)
    if models is not None and not (models / "module_segmenter.pt").exists():
        print(f"{models / 'module_segmenter.pt'} not found (run `dvc repro`): ground-truth masks only")
        models = None
    result = sweep(args.step_v, args.frames, models, figure=args.figure and Path(args.figure))
    print(table(result))
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
