"""Stage `context_gap`: does a module inside a chain look to each controller like a single module?

    python -m src.stages.context_gap --models models --out reports/learning/context_gap.json

Every controller is trained on single modules only. For `pairs` random (current v, target u)
voltage triples the sim shows the same module state twice: as a single module, and as module
`position` of a `chain_modules` chain whose other modules sit at random voltages (the same in the
chain's current and target image, so only the module under test changes). Learned perception
(`perception: oracle` for ground truth), each controller in its own frame. The report gives, per
controller, how far its Δv = v̂ − v from the chain image is from its Δv from the single image (0: the
chain context is invisible to it), and each one's error against the true Δv = u − v.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from src.config import load_params, load_rig_config
from src.control.controller import WholeBodyController
from src.control.variants import build_controller
from src.data import atomic
from src.rig.sim import SimRig

log = logging.getLogger("context_gap")


def variant(checkpoint: str) -> dict:
    """A learned controller without reconstruction: a pair whose masks miss a channel shows that as error."""
    return {"kind": "learned", "checkpoint": checkpoint, "perception": "learned", "reconstruct": False, "gain": None}


def delta(ctrl: WholeBodyController, current, target, volts: np.ndarray, module: int) -> np.ndarray | None:
    """Δv the controller asks of `module`, or None when perception miscounts the modules."""
    try:
        ctrl.set_target(target, n_modules=len(volts))
    except ValueError:
        return None
    step = ctrl.step(current, volts)
    return None if step.skipped else step.v_hat[module] - volts[module]


def summarize(rows: list[dict]) -> dict:
    ok = [r for r in rows if r["single"] is not None and r["chain"] is not None]
    if not ok:
        return {"pairs": len(rows), "usable": 0}
    single, chain = np.array([r["single"] for r in ok]), np.array([r["chain"] for r in ok])
    truth = np.array([r["truth"] for r in ok])
    return {"pairs": len(rows), "usable": len(ok),
            "disagreement_volts": round(float(np.abs(chain - single).mean()), 4),
            "single_error_volts": round(float(np.abs(single - truth).mean()), 4),
            "chain_error_volts": round(float(np.abs(chain - truth).mean()), 4)}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--models", default="models")
    ap.add_argument("--out", default="reports/learning/context_gap.json")
    ap.add_argument("--params", default="params.yaml")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    torch.set_flush_denormal(True)
    p = load_params("context_gap", args.params)
    rig_cfg = load_rig_config("sim")
    cache: dict = {}
    controllers = {name: build_controller(name, variant(f"controller_{name}.pt"), models_dir=args.models,
                                          v_max=float(rig_cfg["v_max"]), perception=p.get("perception"), cache=cache)
                   for name in p["variants"]}
    rng = np.random.default_rng(int(p["seed"]))
    n_chain, pos = int(p["chain_modules"]), int(p["position"]) - 1
    if not 0 <= pos < n_chain:
        raise ValueError(f"context_gap.position must be 1..{n_chain}, got {p['position']}")
    rows: dict[str, list[dict]] = {name: [] for name in controllers}
    with SimRig(rig_cfg, 1) as single, SimRig(rig_cfg, n_chain) as chain:
        for _ in tqdm(range(int(p["pairs"])), desc="context gap", unit="pair"):
            v, u = rng.uniform(0, 5, 3).round(2), rng.uniform(0, 5, 3).round(2)
            others = rng.uniform(0, 4, (n_chain, 3)).round(2)
            cur_chain, tgt_chain = others.copy(), others.copy()
            cur_chain[pos], tgt_chain[pos] = v, u
            frames = {"single": (single.step(v[None]), single.step(u[None])),
                      "chain": (chain.step(cur_chain), chain.step(tgt_chain))}
            for name, ctrl in controllers.items():
                rows[name].append({"truth": (u - v).tolist(),
                                   "single": _list(delta(ctrl, frames["single"][0], frames["single"][1], v[None], 0)),
                                   "chain": _list(delta(ctrl, frames["chain"][0], frames["chain"][1], cur_chain,
                                                        pos))})
    report = {"chain_modules": n_chain, "position": pos + 1, "perception": p.get("perception") or "learned",
              "results": {name: summarize(r) for name, r in rows.items()}}
    atomic.write_json(args.out, report)
    atomic.write_json(Path(args.out).with_name(Path(args.out).stem + "_pairs.json"), rows)
    log.info("%s", json.dumps(report["results"]))


def _list(a: np.ndarray | None) -> list[float] | None:
    return None if a is None else np.round(a, 4).tolist()


if __name__ == "__main__":
    main()
