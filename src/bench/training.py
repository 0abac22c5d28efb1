"""Seconds per training step of the voltage predictor and the reconstructors, in fp32 and under bf16 autocast.

    python -m src.bench training

Each network runs its `params.yaml` batch on synthetic inputs of the real sizes (step time does not depend on what
the masks show), the precisions taking turns (fp32, bf16, fp32, bf16, ...) so that a machine whose speed drifts
under the benchmark moves both alike: the ratio is the figure to read. The controller is also timed the way it
would train without `pooled_masks`: unpacking and pooling its 96 px set at every step. On hardware without bf16
the bf16 rows run emulated, slower than fp32, which is why training falls back to fp32 there.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from torch import nn

from src.bench import write_report
from src.config import ROOT, load_params, load_perception_chain
from src.core.training import autocast
from src.learning.maskset import unpack
from src.learning.models import Reconstructor, build_predictor, controller_input, reconstructor_input
from src.learning.train import bce_dice_loss

PARAMS = ROOT / "params.yaml"


def _section(name: str) -> dict:
    return {k: v for k, v in load_params(name, PARAMS).items() if k != "profile"}


def _controller(cpu: torch.device, rng: np.random.Generator) -> dict[str, Callable[[str], None]]:
    """Steps of the voltage predictor: from a set pooled once (as it trains) and from the packed 96 px set."""
    cfg, size = _section("controller_paper"), int(load_perception_chain()["patches"]["size"])
    arch, batch = cfg["arch"], int(cfg["batch_size"])
    model = build_predictor({"arch": arch})  # as a checkpoint's meta builds it: 3 mask channels, 9 inputs
    opt, loss_fn = torch.optim.Adam(model.parameters()), nn.SmoothL1Loss(beta=float(cfg["smooth_l1_beta"]))
    packed = np.packbits(rng.random((4 * batch, 3, size, size)) > 0.5, axis=-1)
    pooled = model.pool(torch.from_numpy(unpack(packed)))
    volts, y = torch.rand(batch, 3) * 5, torch.rand(batch, 3)

    def step(masks: Callable[[np.ndarray], torch.Tensor], precision: str) -> None:
        a, p = rng.choice(len(packed), batch), rng.choice(len(packed), batch)
        x = controller_input(masks(a), masks(p), volts, 5.0)
        with autocast(precision, cpu):
            out = model(x)
        loss = loss_fn(out.float(), y)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    return {"controller": lambda precision: step(lambda i: pooled[torch.from_numpy(i)], precision),
            "controller_unpooled": lambda precision: step(lambda i: torch.from_numpy(unpack(packed[i])), precision)}


def _reconstructor(cpu: torch.device, rng: np.random.Generator) -> Callable[[str], None]:
    cfg, size = _section("reconstructor"), int(load_perception_chain()["patches"]["size"])
    model = Reconstructor(int(cfg["arch"]["base"]))
    opt, batch = torch.optim.Adam(model.parameters()), int(cfg["batch_size"])
    masks, volts = torch.from_numpy(rng.random((batch, 3, size, size)) > 0.5), torch.rand(batch, 3) * 5

    def step(precision: str) -> None:
        with autocast(precision, cpu):
            logits = [model(reconstructor_input(masks, volts, c, 5.0), c) for c in range(3)]
        loss = sum(bce_dice_loss(out.float(), masks[:, c]) for c, out in enumerate(logits)) / 3
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    return step


def _seconds_per_step(step: Callable[[str], None], precision: str, steps: int) -> float:
    t0 = time.perf_counter()
    for _ in range(steps):
        step(precision)
    return (time.perf_counter() - t0) / steps


def main(rounds: int = 3, steps: int = 5, out: Path | None = None) -> dict:
    torch.manual_seed(0)
    cpu, rng = torch.device("cpu"), np.random.default_rng(0)
    networks = {**_controller(cpu, rng), "reconstructor": _reconstructor(cpu, rng)}
    figures = {}
    for name, step in networks.items():
        step("fp32"), step("bf16")  # warm-up: first calls pick kernels and allocate
        times: dict[str, list[float]] = {"fp32": [], "bf16": []}
        for _ in range(rounds):
            for precision in times:
                times[precision].append(_seconds_per_step(step, precision, steps))
        fp32, bf16 = statistics.median(times["fp32"]), statistics.median(times["bf16"])
        figures[name] = {"fp32_s_per_step": round(fp32, 4), "bf16_s_per_step": round(bf16, 4),
                         "bf16_speedup": round(fp32 / bf16, 2)}
    as_trained = figures["controller_unpooled"]["fp32_s_per_step"] / figures["controller"]["bf16_s_per_step"]
    report = {"networks": figures, "bf16_native": bool(torch.ops.mkldnn._is_mkldnn_bf16_supported()),
              "controller_speedup_as_trained": round(as_trained, 2), "threads": torch.get_num_threads(),
              "device": "cpu"}
    write_report("training", report, out)
    return report


if __name__ == "__main__":
    main()
