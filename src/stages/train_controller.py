"""Stage `controller_*` / `reconstructor`: train the voltage predictor (one variant) or the reconstructor.

    python -m src.stages.train_controller --section controller_paper --data data/learning/augmented.npz \
        --out models/controller_paper.pt --report reports/learning
    python -m src.stages.train_controller --section reconstructor --data data/learning/augmented.npz \
        --out models/reconstructor.pt --report reports/learning

A variant is a params section (pairs, what the network predicts, gain, data set), not a code path.
Per-evaluation train/val curves go to reports/learning/<section>_curve.csv and MLflow.
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
from pathlib import Path

import torch

from src.config import load_params
from src.data import atomic
from src.learning.train import train_controller, train_reconstructor
from src.perception.segmenter import default_device
from src.tracking import mlflow_run

log = logging.getLogger("train_controller")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--section", required=True)
    ap.add_argument("--data", required=True, help="a mask set (.npz) from the augment stage")
    ap.add_argument("--out", required=True)
    ap.add_argument("--report", default="reports/learning")
    ap.add_argument("--params", default="params.yaml")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    torch.set_flush_denormal(True)
    cfg = load_params(args.section, args.params)
    device = default_device()
    out, report = Path(args.out), Path(args.report)
    train = train_reconstructor if cfg["kind"] == "reconstructor" else train_controller
    with mlflow_run("learning", args.section, tags={"stage": args.section, "profile": cfg["profile"]}) as run:
        run.log_params(cfg)
        result = train(cfg, args.data, out, out.parent / "resume" / out.name, on_eval=lambda r: None, device=device)
        history = result["history"]
        report.mkdir(parents=True, exist_ok=True)
        with (report / f"{args.section}_curve.csv").open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(history[0]))
            writer.writeheader()
            writer.writerows(history)
        summary = {k: result[k] for k in result if k not in ("history", "meta")} | {"final": history[-1],
                                                                                   "device": str(device)}
        atomic.write_json(report / f"{args.section}.json", summary)
        run.log_history(history)
        run.log_metrics({"train_s": result["train_s"], "data_loading_frac": result["data_loading_frac"]})
        run.log_artifact(report / f"{args.section}_curve.csv")
        run.log_artifact(out, "checkpoint")
    log.info("%s: %s", args.section, json.dumps(summary))


if __name__ == "__main__":
    main()
