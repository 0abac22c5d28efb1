"""Perception latency for one whole-body image, by module count (target ≤ 400 ms for N = 5 on 2 cores).

Module segmenter + extractor + actuator segmenter on all patches (one batched call) + mask ordering,
timed with `LearnedPerception.observe` on held-out captures; median over repeated runs. Twice: in the
paper's box frames and in the canonical module frames `ours` uses (the frame fit, the mount's roll).
"""

from __future__ import annotations

import statistics
import time

import torch

from src.bench import write_report
from src.config import ROOT, load_params, load_perception_chain
from src.data.atomic import read_png
from src.data.capture import read_manifest
from src.perception.frames import FrameConfig
from src.perception.pipeline import LearnedPerception


def main(images_per_n: int = 4, repeats: int = 3) -> None:
    torch.set_flush_denormal(True)
    thresh = float(load_perception_chain()["module_score_thresh"])
    perception = LearnedPerception(ROOT / "models/module_segmenter.pt", ROOT / "models/actuator_segmenter.pt",
                                   module_score_thresh=thresh)
    heldout = ROOT / "data/capture/heldout"
    records = read_manifest(heldout)
    first = read_png(heldout / records[0]["file"])
    canonical = FrameConfig.from_dict({**load_params("mask_dataset_ours", ROOT / "params.yaml")["frame"],
                                       "image_height": first.shape[0]})
    report = {}
    for name, frame in (("box", None), ("canonical", canonical)):
        perception.observe(first, frame)  # warm-up
        latency, detected = {}, {}
        for n in sorted({r["n_modules"] for r in records}):
            images = [read_png(heldout / r["file"]) for r in records if r["n_modules"] == n][:images_per_n]
            times, counts = [], []
            for _ in range(repeats):
                for image in images:
                    t0 = time.perf_counter()
                    obs = perception.observe(image, frame)
                    times.append(1000 * (time.perf_counter() - t0))
                    counts.append(obs.n_modules)
            latency[str(n)] = round(statistics.median(times), 1)
            detected[str(n)] = round(statistics.mean(counts), 2)
        report[name] = {"latency_ms": latency, "mean_modules_detected": detected}
    write_report("perception", {"latency_ms": report["box"]["latency_ms"],
                                "latency_canonical_ms": report["canonical"]["latency_ms"], "target_ms_n5": 400,
                                "mean_modules_detected": report["box"]["mean_modules_detected"],
                                "threads": torch.get_num_threads(), "device": str(perception.device)})


if __name__ == "__main__":
    main()
