"""Perception latency for one whole-body image, by module count (target ≤ 400 ms for N = 5 on 2 cores).

Module segmenter + extractor + actuator segmenter on all patches (one batched call) + mask ordering,
timed with `LearnedPerception.observe` on held-out captures; median over repeated runs.
"""

from __future__ import annotations

import statistics
import time

import torch

from src.bench import write_report
from src.config import ROOT, load_params
from src.data.atomic import read_png
from src.data.capture import read_manifest
from src.perception.pipeline import LearnedPerception


def main(images_per_n: int = 4, repeats: int = 3) -> None:
    torch.set_flush_denormal(True)
    thresh = float(load_params("perception", ROOT / "params.yaml")["module_score_thresh"])
    perception = LearnedPerception(ROOT / "models/module_segmenter.pt", ROOT / "models/actuator_segmenter.pt",
                                   module_score_thresh=thresh)
    heldout = ROOT / "data/capture/heldout"
    records = read_manifest(heldout)
    perception.observe(read_png(heldout / records[0]["file"]))  # warm-up
    latency, detected = {}, {}
    for n in sorted({r["n_modules"] for r in records}):
        images = [read_png(heldout / r["file"]) for r in records if r["n_modules"] == n][:images_per_n]
        times, counts = [], []
        for _ in range(repeats):
            for image in images:
                t0 = time.perf_counter()
                obs = perception.observe(image)
                times.append(1000 * (time.perf_counter() - t0))
                counts.append(obs.n_modules)
        latency[str(n)] = round(statistics.median(times), 1)
        detected[str(n)] = round(statistics.mean(counts), 2)
    write_report("perception", {"latency_ms": latency, "target_ms_n5": 400, "mean_modules_detected": detected,
                                "threads": torch.get_num_threads(), "device": str(perception.device)})


if __name__ == "__main__":
    main()
