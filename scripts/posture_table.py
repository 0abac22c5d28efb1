"""Which target posture holds an experiment's mean up? Final normalized MSE per (series, N, posture).

    python -m scripts.posture_table                                     # reports/experiments/structural
    python -m scripts.posture_table --exp-dir reports/experiments/mask_loss --series ours paper

The summary's tables average over the target postures, and one posture that bends in depth (`backward`) can
hold a mean up while the other four sit near the noise floor. Reads the experiment's run summaries
(`runs/*/summary.json`, DVC outputs of `evaluate@<exp>`), nominal runs only, trials averaged; `report` puts the
structural one in reports/summary.md.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from src.experiments.summary import load_experiment, posture_table


def load_runs(exp_dir: Path) -> list[dict]:
    exp = load_experiment(exp_dir.parent, exp_dir.name)
    if exp is None or not exp["runs"]:
        raise FileNotFoundError(f"{exp_dir}: no metrics.json or run summaries "
                                f"(run `dvc repro evaluate@{exp_dir.name}`)")
    return exp["runs"]


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--exp-dir", type=Path, default=Path("reports/experiments/structural"))
    ap.add_argument("--series", nargs="*", default=None, help="variants to show (default: every one that ran)")
    args = ap.parse_args(argv)
    runs = load_runs(args.exp_dir)
    series = args.series or list(dict.fromkeys(r["series"] for r in runs))
    print("\n".join(posture_table(runs, series)))


if __name__ == "__main__":
    main()
