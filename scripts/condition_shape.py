"""Each condition of an experiment against its nominal runs: in the image metric, and in shape.

    python -m scripts.condition_shape                                  # the perturbation and payload records
    python -m scripts.condition_shape --metrics reports/experiments/payload/metrics.json --series ours

The image metric is the MSE of raw RGB images, so a condition that changes pixels at the target shape (a dimmer
light, a visible mass, a transformed feedback image) lifts the lowest value it can reach there: the experiment's
`condition_floor_nmse`, the target's own voltages under the condition. The shape errors (sim ground truth, world
mm) do not depend on the pixels, so their ratio to nominal says whether the controller coped. Reads only an
experiment's `metrics.json` (committed, so this runs on a fresh clone).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

DEFAULT_METRICS = ("reports/experiments/perturbation/metrics.json", "reports/experiments/payload/metrics.json")
NOMINAL = "nominal"


def _ratio(a: float | None, b: float | None) -> float | None:
    return None if a is None or not b else round(a / b, 2)


def condition_rows(metrics: dict, series: str) -> list[dict]:
    """One row per (condition, N) of `series` that has nominal runs at the same N."""
    results = metrics["results"]
    if series not in results:
        raise KeyError(f"{metrics.get('experiment', 'metrics')}: no series {series!r} (has {sorted(results)})")
    rows = []
    for condition in metrics["conditions"]:
        if condition == NOMINAL:
            continue
        for n, r in sorted(results.get(f"{series}:{condition}", {}).items(), key=lambda kv: int(kv[0])):
            nominal = results[series].get(n)
            if nominal is None:
                continue
            rows.append({
                "experiment": metrics.get("experiment"), "series": series, "condition": condition, "n_modules": int(n),
                "runs": r.get("runs"), "nominal_runs": nominal.get("runs"),
                "nmse": r["final_nmse_mean"], "nominal_nmse": nominal["final_nmse_mean"],
                "condition_floor_nmse": r.get("condition_floor_nmse_mean"),
                "tip_mm": r["final_tip_error_mm_mean"], "nominal_tip_mm": nominal["final_tip_error_mm_mean"],
                "backbone_mm": r["final_backbone_error_mm_mean"],
                "nominal_backbone_mm": nominal["final_backbone_error_mm_mean"],
                "nmse_ratio": _ratio(r["final_nmse_mean"], nominal["final_nmse_mean"]),
                "tip_ratio": _ratio(r["final_tip_error_mm_mean"], nominal["final_tip_error_mm_mean"]),
                "backbone_ratio": _ratio(r["final_backbone_error_mm_mean"], nominal["final_backbone_error_mm_mean"]),
            })
    return rows


def table(rows: list[dict]) -> str:
    def cell(value: float | None, ratio: float | None, nd: int) -> str:
        return "–" if value is None else f"{value:.{nd}f}" + ("" if ratio is None else f" ({ratio:.2f}×)")

    lines = ["| series | condition | N | runs | final NMSE | its floor | tip error mm | backbone error mm |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        floor = "–" if r["condition_floor_nmse"] is None else f"{r['condition_floor_nmse']:.2f}"
        lines.append(f"| {r['series']} | {r['condition']} | {r['n_modules']} | {r['runs']} (nominal "
                     f"{r['nominal_runs']}) | {cell(r['nmse'], r['nmse_ratio'], 2)} | {floor} | "
                     f"{cell(r['tip_mm'], r['tip_ratio'], 1)} | {cell(r['backbone_mm'], r['backbone_ratio'], 1)} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--metrics", type=Path, nargs="+", default=[Path(p) for p in DEFAULT_METRICS])
    parser.add_argument("--series", nargs="+", default=["ours", "paper"])
    args = parser.parse_args(argv)
    rows = []
    for path in args.metrics:
        if not path.is_file():
            raise SystemExit(f"{path}: no such metrics file (run `dvc repro` or pass --metrics)")
        metrics = json.loads(path.read_text())
        rows += [row for s in args.series if s in metrics["results"] for row in condition_rows(metrics, s)]
    print(table(rows))


if __name__ == "__main__":
    main()
