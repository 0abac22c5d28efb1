"""The training loop the segmenter, controller and reconstructor trainers share, in plain functions.

A run is `iterations` optimizer steps under a warm-up + cosine learning-rate schedule. Every few steps the
trainer saves a resume state (its checkpoint plus optimizer, step, history and a fingerprint of config and
data); a rerun whose fingerprint matches continues from it, any other starts over.

`precision: bf16` runs the forward pass under bfloat16 autocast where the hardware computes in bf16 (a CUDA GPU,
or a CPU with AVX-512 BF16 or AMX); weights, optimizer state and losses stay fp32. Elsewhere it falls back to fp32,
since emulated bf16 is slower than fp32, and the trainer's report says which precision ran.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import time
from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext
from pathlib import Path
from typing import Any, TypeVar

import torch
from tqdm import tqdm

from src.data.atomic import load_torch

log = logging.getLogger(__name__)
B = TypeVar("B")


def warmup_cosine(step: int, total: int, base: float, final_frac: float, warmup: int = 0,
                  warmup_start: float | None = None) -> float:
    """Learning rate at `step` of `total`: a linear warm-up over the first `warmup` steps, then a cosine from
    `base` down to `final_frac` × `base` at the last step.

    The warm-up starts at `warmup_start` × `base` and would reach `base` at step `warmup`; without
    `warmup_start` it starts at `base / warmup` and reaches `base` at its last step (`warmup - 1`).
    """
    if step < warmup:
        if warmup_start is None:
            return base * (step + 1) / warmup
        return base * (warmup_start + (1 - warmup_start) * step / warmup)
    t = min(1.0, (step - warmup) / max(1, total - warmup))
    return base * (final_frac + (1 - final_frac) * 0.5 * (1 + math.cos(math.pi * t)))


PRECISIONS = ("fp32", "bf16")


def resolve_precision(requested: str, device: torch.device) -> str:
    """The precision a run will use: `requested` ('fp32' or 'bf16'), or fp32 where bf16 is not native."""
    if requested not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {requested!r}")
    if requested == "bf16" and device.type == "cpu" and not torch.ops.mkldnn._is_mkldnn_bf16_supported():
        log.info("bf16 requested, but this CPU has no native bf16 arithmetic: training in fp32")
        return "fp32"
    if requested == "bf16" and device.type == "cuda" and not torch.cuda.is_bf16_supported():
        return "fp32"
    return requested


def autocast(precision: str, device: torch.device) -> AbstractContextManager:
    """The forward pass's context for a resolved precision (see `resolve_precision`)."""
    if precision == "bf16":
        return torch.autocast(device.type, dtype=torch.bfloat16)
    return nullcontext()


def config_fingerprint(cfg: dict, data: Path, head_bytes: int | None = None) -> str:
    """16 hex digits naming a config and its training data: the whole file, or (`head_bytes`) its first
    bytes and its size, so that a large file is not read once more just to be recognized."""
    h = hashlib.sha256(json.dumps(cfg, sort_keys=True).encode())
    if head_bytes is None:
        h.update(data.read_bytes())
    else:
        with data.open("rb") as f:
            h.update(f.read(head_bytes))
        h.update(str(data.stat().st_size).encode())
    return h.hexdigest()[:16]


def load_resume(path: Path | None, fingerprint: str, model: torch.nn.Module, opt: torch.optim.Optimizer,
                name: str, device: Any = "cpu") -> tuple[int, list]:
    """Load a resume state into `model` and `opt` if `path` holds one with this fingerprint; the step to
    start from and the history so far (0 and [] otherwise)."""
    if path is None or not path.is_file():
        return 0, []
    state = load_torch(path, f"{name}'s resume state (delete it to start over)", device)
    if state.get("fingerprint") != fingerprint:
        log.info("%s: resume state is for another config or data set; starting over", path)
        return 0, []
    model.load_state_dict(state["state_dict"])
    opt.load_state_dict(state["optimizer"])
    log.info("resuming %s at step %d", name, state["step"])
    return int(state["step"]), list(state["history"])


def resume_state(opt: torch.optim.Optimizer, step: int, history: list, fingerprint: str) -> dict:
    """What a resume state adds to the trainer's own checkpoint (the model's weights and config)."""
    return {"optimizer": opt.state_dict(), "step": step, "history": history, "fingerprint": fingerprint}


def run_steps(opt: torch.optim.Optimizer, start: int, total: int, lr: Callable[[int], float],
              batch: Callable[[int], B], step: Callable[[int, B], dict | None], desc: str,
              checkpoint_every: int = 0, checkpoint: Callable[[int], None] | None = None) -> tuple[float, float]:
    """Steps `start` to `total - 1` under a progress bar: fetch `batch(i)`, set every group's rate to `lr(i)`,
    run `step(i, batch)` (a dict it returns goes on the bar), and after every `checkpoint_every`-th step but
    the last call `checkpoint(steps_done)`. Returns the loop's seconds and those spent fetching batches."""
    t0, load_s = time.perf_counter(), 0.0
    bar = tqdm(range(start, total), desc=desc, unit="it", initial=start, total=total)
    for i in bar:
        tl = time.perf_counter()
        data = batch(i)
        load_s += time.perf_counter() - tl
        for group in opt.param_groups:
            group["lr"] = lr(i)
        shown = step(i, data)
        if shown:
            bar.set_postfix(**shown)
        if checkpoint is not None and (i + 1) % checkpoint_every == 0 and i + 1 < total:
            checkpoint(i + 1)
    return time.perf_counter() - t0, load_s


def report(history: list, start: int, total: int, elapsed: float, load_s: float) -> dict:
    """The summary every trainer returns: history, wall time, and the share of it spent loading data."""
    return {"history": history, "train_s": round(elapsed, 1), "iterations": total, "resumed_from": start,
            "data_loading_frac": round(load_s / max(elapsed, 1e-9), 3)}
