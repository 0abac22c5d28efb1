"""Default-profile capture time on this machine (target: grid + poses under 5 minutes).

The physical rig needs ≈30 min (≈25 min grid, ≈5 min poses, settling ≈1 s per sample).
"""

from __future__ import annotations

import tempfile

from src.bench import write_report
from src.config import ROOT, load_params
from src.stages.capture import run_capture


def main() -> None:
    params = load_params("capture", ROOT / "params.yaml")
    with tempfile.TemporaryDirectory(prefix="bench_capture_") as out:
        s = run_capture(params, out)
    samples = s["grid"]["planned"] + s["poses"]["planned"]
    write_report("capture", {
        "profile": "default", "grid_s": s["grid_s"], "poses_s": s["poses_s"],
        "total_s": round(s["grid_s"] + s["poses_s"], 1), "target_total_s": 300,
        "grid_samples": s["grid"]["planned"], "pose_samples": s["poses"]["planned"],
        "ms_per_sample": round(1000 * (s["grid_s"] + s["poses_s"]) / samples, 1),
    })


if __name__ == "__main__":
    main()
