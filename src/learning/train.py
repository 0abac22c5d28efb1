"""Training of the voltage predictor and the mask reconstructor, and their held-out evaluation.

Splits are made on the grid sample a pair comes from (`MaskSet.base`): every augmented copy of a
held-out pose is held out too, so no variant of a validation pose is ever trained on. The reconstructor's
masks stay bit-packed in memory and are unpacked batch by batch; the controller's are pooled to its network's
input size once (`pooled_masks`). `precision` (src/core/training.py) picks fp32 or bf16 autocast.

Controller pairs (the paper's): anchor and partner drawn at random from the training set; input =
(anchor mask, partner mask, anchor voltage map), target = partner voltage. Adam, Smooth L1, cosine
learning-rate schedule over a fixed iteration budget.

Random pairs let a network ignore the current state (the partner's masks alone name its voltage),
so the loop only smooths one guess. Ours mixes in `near_fraction` near pairs, whose partner is a
grid sample within `near_radius_v` of the anchor on every muscle, and predicts Δv = partner − anchor:
close to the target the answer then depends on where the robot is now.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from torch import nn

from src.core.labels import MUSCLES
from src.core.training import (
    autocast,
    config_fingerprint,
    load_resume,
    report,
    resolve_precision,
    resume_state,
    run_steps,
    warmup_cosine,
)
from src.learning.maskset import MaskSet, load_maskset, unpack
from src.learning.models import (
    MaskFiller,
    Reconstructor,
    VoltageEstimator,
    VoltagePredictor,
    build_predictor,
    controller_input,
    reconstructor_input,
    save_checkpoint,
)

FINAL_LR_FRAC = 0.02  # the cosine ends at 0.02 × lr
FINGERPRINT_HEAD = 1 << 20  # a mask set is named by its first MiB and its size, not read in full once more


def split_by_base(base: np.ndarray, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices of training and validation pairs; a grid sample's copies all fall on one side."""
    bases = np.unique(base)
    n_val = min(max(1, int(round(val_fraction * len(bases)))), len(bases) - 1)
    if len(bases) < 2:
        raise ValueError(f"need at least 2 grid samples to split, got {len(bases)}")
    val_bases = np.random.default_rng(seed).permutation(bases)[:n_val]
    is_val = np.isin(base, val_bases)
    return np.nonzero(~is_val)[0], np.nonzero(is_val)[0]


def sample_pairs(rng: np.random.Generator, idx: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Random anchor/partner pairs from the index set (the paper's pairing)."""
    return rng.choice(idx, n), rng.choice(idx, n)


class PairSampler:
    """Anchor/partner pairs from `idx`: a `near_fraction` of near pairs (partner from a grid sample within
    `near_radius_v` volts of the anchor's on every muscle, any augmented copy), the rest random."""

    def __init__(self, idx: np.ndarray, volts: np.ndarray, base: np.ndarray, near_fraction: float = 0.0,
                 near_radius_v: float = 1.0) -> None:
        if not 0.0 <= near_fraction <= 1.0:
            raise ValueError(f"near_fraction must be in [0, 1], got {near_fraction}")
        self.idx, self.near_fraction = np.asarray(idx), float(near_fraction)
        if self.near_fraction == 0.0:
            return
        bases, first = np.unique(base[self.idx], return_index=True)
        self.copies = [self.idx[base[self.idx] == b] for b in bases]  # indices of each base's copies
        self.base_pos = {int(b): k for k, b in enumerate(bases)}
        base_volts = volts[self.idx[first]]
        close = np.abs(base_volts[:, None, :] - base_volts[None, :, :]).max(-1) <= near_radius_v + 1e-6
        self.neighbours = [np.nonzero(row)[0] for row in close]  # includes the base itself (Δv = 0)
        self.base = base

    def __call__(self, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
        anchors, partners = sample_pairs(rng, self.idx, n)
        if self.near_fraction == 0.0:
            return anchors, partners
        for k in np.nonzero(rng.random(n) < self.near_fraction)[0]:
            near = self.neighbours[self.base_pos[int(self.base[anchors[k]])]]
            partners[k] = rng.choice(self.copies[int(rng.choice(near))])
        return anchors, partners


def pooled_masks(model: VoltagePredictor, packed: np.ndarray, device: torch.device, chunk: int = 1024) -> torch.Tensor:
    """Every sample's bit-packed masks, unpacked and area-averaged to the network's input size once: (N, C, s, s)
    float32 on `device`. A batch is then a gather, and the forward pass, which pools the same way, sees its own
    input size and pools nothing (a 96 px set at 32 px: a ninth of the memory, a fifth off every step)."""
    return torch.cat([model.pool(torch.from_numpy(unpack(packed[i:i + chunk]))).to(device)
                      for i in range(0, len(packed), chunk)])


def controller_batch(masks: torch.Tensor, volts: np.ndarray, anchors: np.ndarray, partners: np.ndarray, v_max: float,
                     predicts: str, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    """Network input (B, 9, s, s) from the set's (pooled) masks and target (B, 3) in units of V_max."""
    current, target = masks[torch.from_numpy(anchors)].to(device), masks[torch.from_numpy(partners)].to(device)
    va, vp = torch.from_numpy(volts[anchors]).to(device), torch.from_numpy(volts[partners]).to(device)
    y = (vp - va) / v_max if predicts == "delta" else vp / v_max
    return controller_input(current, target, va, v_max), y


def _setup(cfg: dict, data: Path) -> tuple[MaskSet, np.ndarray, np.ndarray, dict]:
    """The packed mask set, its train/val split, and the meta every checkpoint trained on it carries."""
    torch.manual_seed(int(cfg["seed"]))
    ms = load_maskset(data, unpack=False)
    train_idx, val_idx = split_by_base(ms.base, float(cfg["val_fraction"]), int(cfg["split_seed"]))
    meta = {"kind": cfg["kind"], "arch": dict(cfg["arch"]), "patch": ms.meta["patch"], "v_max": float(ms.meta["v_max"]),
            "channel_order": list(MUSCLES), "trained_on": data.name,
            "split": {"val_fraction": float(cfg["val_fraction"]), "seed": int(cfg["split_seed"])}}
    if "frame" in ms.meta:  # canonical module frames (ours); absent: the paper's box frame
        meta["frame"] = ms.meta["frame"]
    return ms, train_idx, val_idx, meta


def _schedule(cfg: dict, warmup: int = 0) -> Callable[[int], float]:
    total, base = int(cfg["iterations"]), float(cfg["lr"])
    return lambda step: warmup_cosine(step, total, base, FINAL_LR_FRAC, warmup)


def _checkpointer(path: Path | None, model: nn.Module, meta: dict, opt: torch.optim.Optimizer, history: list,
                  fingerprint: str) -> Callable[[int], None] | None:
    """What saves the resume state after a step (None: no resume state is kept)."""
    if path is None:
        return None
    return lambda step: save_checkpoint(path, model, meta, resume_state(opt, step, history, fingerprint))


def _finish(out: Path, model: nn.Module, meta: dict, history: list, resume_path: Path | None, start: int,
            total: int, elapsed: float, load_s: float) -> dict:
    """Save the final checkpoint, drop the resume state, and report the run."""
    save_checkpoint(out, model, meta, {"history": history})
    if resume_path:
        resume_path.unlink(missing_ok=True)
    return report(history, start, total, elapsed, load_s) | {"meta": meta}


def _controller_meta(cfg: dict, ms: MaskSet, meta: dict) -> dict:
    """The set-up meta plus what rebuilds and drives this controller variant."""
    meta |= {"variant": cfg["variant"], "gain": float(cfg["gain"]), "predicts": cfg["predicts"], "pairs": cfg["pairs"],
             "augmentation": ms.meta.get("augmentation")}
    if ms.masks.shape[1] != 3:  # a second view's channel after L, C, R (ours_2view)
        meta |= {"mask_channels": int(ms.masks.shape[1]), "views": ms.meta["views"],
                 "side_frame": ms.meta["side_frame"]}
    if cfg.get("near_fraction"):
        meta["near_pairs"] = {"fraction": float(cfg["near_fraction"]), "radius_v": float(cfg["near_radius_v"])}
    return meta


def train_controller(cfg: dict, data: str | Path, out: str | Path, resume_path: str | Path | None = None,
                     on_eval: Callable[[dict], None] | None = None, device: str | torch.device = "cpu") -> dict:
    """Train the voltage predictor on a mask set; saves a `VoltageEstimator` checkpoint to `out`."""
    data, out, device = Path(data), Path(out), torch.device(device)
    ms, train_idx, val_idx, meta = _setup(cfg, data)
    meta = _controller_meta(cfg, ms, meta)
    v_max, predicts = meta["v_max"], cfg["predicts"]
    precision = resolve_precision(cfg.get("precision", "fp32"), device)
    model = build_predictor(meta).to(device)
    masks = pooled_masks(model, ms.masks, device)
    opt = torch.optim.Adam(model.parameters(), lr=float(cfg["lr"]), weight_decay=float(cfg.get("weight_decay", 0)))
    loss_fn = nn.SmoothL1Loss(beta=float(cfg["smooth_l1_beta"]))
    total, batch, every = int(cfg["iterations"]), int(cfg["batch_size"]), int(cfg["eval_every"])
    fingerprint = config_fingerprint(cfg, data, FINGERPRINT_HEAD)
    resume_path = Path(resume_path) if resume_path else None
    start, history = load_resume(resume_path, fingerprint, model, opt, out.name)
    rng = np.random.default_rng([int(cfg["seed"]), start])
    eval_rng = np.random.default_rng(int(cfg["seed"]) + 1)
    near = (float(cfg.get("near_fraction", 0.0)), float(cfg.get("near_radius_v", 1.0)))
    train_pairs = PairSampler(train_idx, ms.volts, ms.base, *near)
    val_pairs = PairSampler(val_idx, ms.volts, ms.base, *near)(eval_rng, min(2048, 8 * batch))
    volts = ms.volts.astype(np.float32)
    running: list[float] = []
    model.train()

    def step(i: int, xy: tuple[torch.Tensor, torch.Tensor]) -> dict | None:
        with autocast(precision, device):
            out = model(xy[0])
        loss = loss_fn(out.float(), xy[1])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        running.append(loss.item())
        if (i + 1) % every != 0 and i + 1 != total:
            return None
        val_loss, val_mae = _controller_val(model, masks, volts, val_pairs, v_max, predicts, loss_fn, device)
        history.append({"step": i + 1, "epoch": round((i + 1) * batch / len(train_idx), 3),
                        "train_loss": float(np.mean(running)), "val_loss": val_loss, "val_mae_volts": val_mae,
                        "lr": opt.param_groups[0]["lr"]})
        running.clear()
        if on_eval:
            on_eval(history[-1])
        model.train()
        return {"val_mae": f"{val_mae:.3f}V"}

    elapsed, load_s = run_steps(
        opt, start, total, _schedule(cfg, int(cfg.get("warmup", 0))),
        lambda i: controller_batch(masks, volts, *train_pairs(rng, batch), v_max, predicts, device), step,
        f"train {out.stem}", every, _checkpointer(resume_path, model, meta, opt, history, fingerprint))
    return _finish(out, model, meta, history, resume_path, start, total, elapsed, load_s) | {
        "train_pairs": int(len(train_idx)), "val_pairs": int(len(val_idx)), "precision": precision}


@torch.no_grad()
def _controller_val(model, masks, volts, pairs, v_max, predicts, loss_fn, device) -> tuple[float, float]:
    """Validation in fp32, as the controller runs."""
    model.eval()
    losses, errs = [], []
    for i in range(0, len(pairs[0]), 256):
        a, p = pairs[0][i:i + 256], pairs[1][i:i + 256]
        x, y = controller_batch(masks, volts, a, p, v_max, predicts, device)
        out = model(x)
        losses.append(loss_fn(out, y).item() * len(a))
        errs.append((out - y).abs().mul(v_max).mean(1).cpu().numpy())
    n = len(pairs[0])
    return float(sum(losses) / n), float(np.concatenate(errs).mean())


def evaluate_controller(controller: VoltageEstimator, ms: MaskSet, anchors: np.ndarray, partners: np.ndarray,
                        seed: int = 0) -> dict:
    """MAE of v̂ against the partner's voltage on given pairs (unpacked `ms`), split into common mode
    (mean of the three voltages) and differential part; anchor dependence = MAE with the anchors
    shuffled across the pairs minus the plain MAE (≈ 0: the model ignores the current state)."""
    def estimate(a: np.ndarray, p: np.ndarray) -> np.ndarray:
        out = [controller.estimate(ms.masks[a[i:i + 256]], ms.masks[p[i:i + 256]], ms.volts[a[i:i + 256]])
               for i in range(0, len(a), 256)]
        return np.concatenate(out)

    truth = ms.volts[partners].astype(float)
    v_hat = estimate(anchors, partners)
    shuffled = estimate(np.random.default_rng(seed).permutation(anchors), partners)
    err = v_hat - truth
    mae = float(np.abs(err).mean())
    common = np.abs(v_hat.mean(1) - truth.mean(1)).mean()
    diff = np.abs((v_hat - v_hat.mean(1, keepdims=True)) - (truth - truth.mean(1, keepdims=True))).mean()
    return {"mae_volts": round(mae, 4), "mae_per_muscle": dict(zip(MUSCLES, np.abs(err).mean(0).round(4).tolist(),
                                                                   strict=True)),
            "mae_common_mode_volts": round(float(common), 4), "mae_differential_volts": round(float(diff), 4),
            "anchor_dependence_volts": round(float(np.abs(shuffled - truth).mean()) - mae, 4), "pairs": len(anchors)}


# --- reconstructor ------------------------------------------------------------------------------
def dice_loss(logits: torch.Tensor, target: torch.Tensor, eps: float = 1.0) -> torch.Tensor:
    """1 − Dice of sigmoid(logits) against a binary target, per sample, averaged."""
    p = torch.sigmoid(logits).flatten(1)
    t = target.float().flatten(1)
    return (1 - (2 * (p * t).sum(1) + eps) / (p.sum(1) + t.sum(1) + eps)).mean()


def bce_dice_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    return nn.functional.binary_cross_entropy_with_logits(logits, target.float()) + dice_loss(logits, target)


def train_reconstructor(cfg: dict, data: str | Path, out: str | Path, resume_path: str | Path | None = None,
                        on_eval: Callable[[dict], None] | None = None, device: str | torch.device = "cpu") -> dict:
    """Train the three channel reconstructors together on the (augmented) mask set."""
    data, out, device = Path(data), Path(out), torch.device(device)
    ms, train_idx, val_idx, meta = _setup(cfg, data)
    v_max = meta["v_max"]
    precision = resolve_precision(cfg.get("precision", "fp32"), device)
    model = Reconstructor(int(cfg["arch"]["base"])).to(device)
    opt = torch.optim.Adam(model.parameters(), lr=float(cfg["lr"]))
    total, batch, every = int(cfg["iterations"]), int(cfg["batch_size"]), int(cfg["eval_every"])
    fingerprint = config_fingerprint(cfg, data, FINGERPRINT_HEAD)
    resume_path = Path(resume_path) if resume_path else None
    start, history = load_resume(resume_path, fingerprint, model, opt, out.name)
    rng = np.random.default_rng([int(cfg["seed"]), start])
    val_sel = np.random.default_rng(int(cfg["seed"]) + 1).choice(val_idx, min(512, len(val_idx)), replace=False)
    volts = torch.from_numpy(ms.volts.astype(np.float32))
    running: list[float] = []
    model.train()

    def fetch(i: int) -> tuple[torch.Tensor, torch.Tensor]:
        idx = rng.choice(train_idx, batch)
        return torch.from_numpy(unpack(ms.masks[idx])).to(device), volts[idx].to(device)

    def step(i: int, mv: tuple[torch.Tensor, torch.Tensor]) -> dict | None:
        masks, v = mv
        with autocast(precision, device):
            logits = [model(reconstructor_input(masks, v, c, v_max), c) for c in range(3)]
        loss = sum(bce_dice_loss(out.float(), masks[:, c]) for c, out in enumerate(logits)) / 3
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        running.append(loss.item())
        if (i + 1) % every != 0 and i + 1 != total:
            return None
        scores = reconstruction_scores(MaskFiller(model, meta, device), unpack(ms.masks[val_sel]), ms.volts[val_sel])
        model.train()
        history.append({"step": i + 1, "epoch": round((i + 1) * batch / len(train_idx), 3),
                        "train_loss": float(np.mean(running)), **{f"val_iou_{k}": x for k, x in scores["iou"].items()}})
        running.clear()
        if on_eval:
            on_eval(history[-1])
        return {"iou": f"{np.mean(list(scores['iou'].values())):.3f}"}

    elapsed, load_s = run_steps(opt, start, total, _schedule(cfg), fetch, step, f"train {out.stem}", every,
                                _checkpointer(resume_path, model, meta, opt, history, fingerprint))
    return _finish(out, model, meta, history, resume_path, start, total, elapsed, load_s) | {"precision": precision}


def reconstruction_scores(filler: MaskFiller, masks: np.ndarray, volts: np.ndarray) -> dict:
    """IoU and Dice of each channel reconstructed from the other two, keyed by the missing channel."""
    iou, dice = {}, {}
    for c, name in enumerate(MUSCLES):
        found = np.ones((len(masks), 3), bool)
        found[:, c] = False
        pred = np.concatenate([filler.fill(masks[i:i + 128], found[i:i + 128], volts[i:i + 128])[0][:, c]
                               for i in range(0, len(masks), 128)])
        truth = masks[:, c]
        inter = (pred & truth).reshape(len(masks), -1).sum(1)
        union = (pred | truth).reshape(len(masks), -1).sum(1)
        total = pred.reshape(len(masks), -1).sum(1) + truth.reshape(len(masks), -1).sum(1)
        iou[name] = round(float(np.mean(np.where(union > 0, inter / np.maximum(union, 1), 1.0))), 4)
        dice[name] = round(float(np.mean(np.where(total > 0, 2 * inter / np.maximum(total, 1), 1.0))), 4)
    return {"iou": iou, "dice": dice}
