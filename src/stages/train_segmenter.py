"""Stage `module_segmenter` / `actuator_segmenter`: train a Mask R-CNN on a COCO set, evaluate on val.

    python -m src.stages.train_segmenter --name module_segmenter \
        --coco data/coco/modules --out models/module_segmenter.pt --report reports/segmenters
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
from pathlib import Path

import torch

from src.config import load_params, load_perception_chain
from src.perception.segmenter import default_device
from src.perception.train import evaluate_coco, train_segmenter
from src.tracking import mlflow_run

log = logging.getLogger("train_segmenter")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--name", required=True, help="params.yaml section: module_segmenter or actuator_segmenter")
    ap.add_argument("--coco", required=True, help="folder with train.json and val.json")
    ap.add_argument("--out", required=True, help="checkpoint path")
    ap.add_argument("--report", required=True, help="folder for <name>.json and <name>_loss.csv")
    ap.add_argument("--patches", action="store_true", help="the images are module-extractor patches")
    ap.add_argument("--params", default="params.yaml")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    torch.set_flush_denormal(True)  # denormals make CPU convolutions crawl late in training
    cfg = load_params(args.name, args.params)
    if args.patches:  # trained on extractor patches: the checkpoint carries how they were cut
        cfg["patch"] = dict(load_perception_chain()["patches"])
    device = default_device()
    coco, out, report = Path(args.coco), Path(args.out), Path(args.report)
    report.mkdir(parents=True, exist_ok=True)
    with mlflow_run("segmenters", args.name, tags={"stage": args.name, "profile": cfg["profile"]}) as run:
        run.log_params(cfg)
        result = train_segmenter(cfg, coco / "train.json", out, out.parent / "resume" / out.name,
                                 device=device)
        with (report / f"{args.name}_loss.csv").open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(result["history"][0]))
            writer.writeheader()
            writer.writerows(result["history"])
        val = evaluate_coco(out, coco / "val.json", device)
        summary = {k: result[k] for k in ("train_s", "iterations", "resumed_from", "data_loading_frac")}
        summary |= {"final_loss": round(result["history"][-1]["loss"], 4), "val": val, "device": str(device)}
        (report / f"{args.name}.json").write_text(json.dumps(summary, indent=2) + "\n")
        run.log_history(result["history"])
        run.log_metrics({f"val_{k}": v for k, v in val.items()} | {"train_s": result["train_s"]})
        run.log_artifact(report / f"{args.name}_loss.csv")
        run.log_artifact(out, "checkpoint")
    log.info("%s: %s", args.name, json.dumps(summary))


if __name__ == "__main__":
    main()
