"""Run one experiment on the rig in use (Hydra; docs/experiments.md).

    python -m src.run_experiment exp=structural                 # rig=sim by default
    python -m src.run_experiment exp=payload rig=hardware       # the physical robot
    python -m src.run_experiment exp=structural target.voltages='[[4,0,1],[0,1,4]]'   # your own target (sim)
    python -m src.run_experiment exp=structural target.image=PATH out_dir=PATH        # any N, from the image
    python -m src.run_experiment exp=ablation perception=oracle steps=12

Experiments: one per conf/exp/<name>.yaml (docs/experiments.md).
Reports go to reports/experiments/<exp>/ (or out_dir) as they are produced, then to MLflow.
Exit status 1 when some runs failed (metrics.json lists them); 2, with one line naming it, when a value, the
output folder or a file is refused or a write fails; 130 on Ctrl-C and 143 on SIGTERM, after a line saying
where it stopped (the rig vented, metrics.json written).
"""

from __future__ import annotations

import sys

import hydra
import torch
from omegaconf import DictConfig, OmegaConf

from src.experiments.runner import run_experiment
from src.experiments.stops import run_cli


@hydra.main(version_base="1.3", config_path="../conf", config_name="config")
def main(cfg: DictConfig) -> None:
    config = OmegaConf.to_container(cfg, resolve=True)
    config.pop("hydra", None)
    torch.set_flush_denormal(True)  # denormals make CPU convolutions crawl
    status = run_cli(run_experiment, config, raise_on_failure=True)
    if status:
        sys.exit(status)


if __name__ == "__main__":
    main()
