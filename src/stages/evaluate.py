"""Stage `evaluate`: one experiment (conf/exp/<name>.yaml) on the rig `params.evaluate.rig` (the sim).

    python -m src.stages.evaluate --exp structural [--params params.yaml] [--out reports/experiments/structural]

params.yaml `evaluate`: `rig`, `perception` (null: each variant's own), `overrides` (Hydra overrides
for every experiment; the smoke profile shrinks sizes with them). Runs that fail (module-count
mismatch, an unusable target) are recorded in metrics.json and do not fail the stage; anything else does
(exit status 2 with one line for a refused value, folder or file; 130/143 on SIGINT/SIGTERM). The folder
is the experiment's own (src/experiments/outputs.py): absent, empty but for DVC's .gitignore (as DVC leaves it
after removing the stage's outs), or holding a previous run's results.
"""

from __future__ import annotations

import argparse
import logging
import sys

import torch

from src.config import load_params
from src.experiments.config import compose_config
from src.experiments.runner import run_experiment
from src.experiments.stops import run_cli


def stage_overrides(exp: str, params: dict, out: str) -> list[str]:
    overrides = [f"exp={exp}", f"rig={params['rig']}", f"out_dir={out}", *params.get("overrides", [])]
    if params.get("perception") is not None:  # an empty one is passed on, and refused there
        overrides.append(f"perception={params['perception']}")
    return overrides


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--exp", required=True, help="a config under conf/exp/")
    ap.add_argument("--params", default="params.yaml")
    ap.add_argument("--out", default=None, help="default: reports/experiments/<exp>")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    torch.set_flush_denormal(True)
    params = load_params("evaluate", args.params)
    cfg = compose_config(stage_overrides(args.exp, params,
                                         args.out if args.out is not None else f"reports/experiments/{args.exp}"))
    run_experiment(cfg)


if __name__ == "__main__":
    sys.exit(run_cli(main))
