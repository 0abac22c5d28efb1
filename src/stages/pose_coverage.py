"""Stage `pose_coverage`: how far the module segmenter's training chains turn, against what it must find.

    python -m src.stages.pose_coverage --out reports/segmenters/coverage.json --figure reports/segmenters/coverage.png

The sets are `capture`'s plans (the training poses, the held-out poses, the held-out hard chains) and the
targets of every experiment `evaluate` runs. For each, per module count: how far the tip module turns in depth
(toward or away from the front camera, which foreshortens it) and in the image plane, and the share of a
set's tips that turn further in depth than any training tip. Measured on the simulated robot (the sim's ground
truth), from the plans' voltages alone.
"""

from __future__ import annotations

import argparse
import json
import logging

import numpy as np

from src.config import load_params, load_rig_config
from src.data import atomic
from src.data.capture import hard_pose_plan, pose_plan, training_pose_plan
from src.data.coverage import coverage_summary, module_turns
from src.experiments import plots
from src.experiments.config import compose_config
from src.experiments.targets import posture_targets

log = logging.getLogger("pose_coverage")
TRAINING = "training"
# the sets, as the figure names them
LABELS = {TRAINING: "training poses", "heldout": "held-out poses", "hard": "hard chains",
          "targets": "experiment targets"}


def target_plans(experiments: list[str]) -> list[tuple[int, np.ndarray]]:
    """(N, volts) of every distinct target posture of the experiments."""
    seen: dict[tuple[int, str], np.ndarray] = {}
    for name in experiments:
        for n, posture, volts in posture_targets(compose_config([f"exp={name}"])):
            seen.setdefault((n, posture), volts)
    return [(n, v) for (n, _), v in sorted(seen.items())]


def plans(capture: dict, experiments: list[str], v_max: float) -> dict[str, list[tuple[int, np.ndarray]]]:
    coherence = tuple(capture["pose_coherence"])

    def volts(samples: list) -> list[tuple[int, np.ndarray]]:
        return [(s.n_modules, np.array(s.volts)) for s in samples]

    return {
        TRAINING: volts(training_pose_plan(capture, v_max)),
        "heldout": volts(pose_plan(int(capture["heldout_per_n"]), capture["module_counts"], v_max,
                                          int(capture["heldout_seed"]), coherence)),
        "hard": volts(hard_pose_plan(int(capture["hard_per_n"]), capture["module_counts"], v_max,
                                            int(capture["hard_seed"]))),
        "targets": target_plans(experiments),
    }


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="reports/segmenters/coverage.json")
    ap.add_argument("--figure", default="reports/segmenters/coverage.png")
    ap.add_argument("--params", default="params.yaml")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    capture, experiments = load_params("capture", args.params), load_params("evaluate", args.params)["experiments"]
    rig_cfg = load_rig_config("sim")  # the sim's ground truth, whatever rig the captures ran on
    sets = plans(capture, list(experiments), float(rig_cfg["v_max"]))
    turns = {name: module_turns(rig_cfg, plan) for name, plan in sets.items()}
    report = {"sets": coverage_summary(turns, TRAINING), "reference": TRAINING,
              "units": "degrees; depth > 0: the lower end away from the front camera"}
    atomic.write_json(args.out, report)
    tips = {LABELS[name]: {n: np.array([c[-1] for c in chains if len(c) == n]) for n in capture["module_counts"]}
            for name, chains in turns.items()}
    plots.plot_tip_turns(args.figure, tips, LABELS[TRAINING])
    print(json.dumps({name: {n: row["tip_depth_deg"]["max"] for n, row in per_n.items()}
                      for name, per_n in report["sets"].items()}))


if __name__ == "__main__":
    main()
