"""Run one experiment on the rig in use (Hydra; docs/experiments.md).

    python -m src.run_experiment exp=structural                 # rig=sim by default
    python -m src.run_experiment exp=payload rig=hardware       # the physical robot
    python -m src.run_experiment exp=structural target.voltages='[[4,0,1],[0,1,4]]'   # your own target (sim)
    python -m src.run_experiment exp=structural target.image=PATH out_dir=PATH        # any N, from the image
    python -m src.run_experiment exp=ablation perception=oracle steps=12

Experiments: conf/exp/ (structural, repeatability, ablation, perturbation, payload, mask_loss, baseline).
Reports go to reports/experiments/<exp>/ (or out_dir) as they are produced, then to MLflow.
Exit status 1 when some runs failed (metrics.json lists them).
"""

from __future__ import annotations

import logging
import sys

import hydra
import torch
from omegaconf import DictConfig, OmegaConf

from src.experiments.runner import ExperimentError, run_experiment

log = logging.getLogger("run_experiment")


@hydra.main(version_base="1.3", config_path="../conf", config_name="config")
def main(cfg: DictConfig) -> None:
    config = OmegaConf.to_container(cfg, resolve=True)
    config.pop("hydra", None)
    torch.set_flush_denormal(True)  # denormals make CPU convolutions crawl
    try:
        run_experiment(config, raise_on_failure=True)
    except ExperimentError as e:
        log.error("%s", e)
        sys.exit(1)


if __name__ == "__main__":
    main()
