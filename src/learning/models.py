"""The voltage predictor I_θ, the mask reconstructor R_φ, and their run-time wrappers.

Input layouts (one source of truth, used by training and by the controller):
  controller     9 channels = current mask L, C, R · target mask L, C, R · voltage map v/V_max L, C, R
                 (two views: 11 = current L, C, R, side · target L, C, R, side · voltage map)
  reconstructor  5 channels = the two present masks (in L, C, R order) · voltage map L, C, R
Checkpoints carry `meta` (patch config, V_max, channel order, variant, gain, what the network
predicts) copied from the data set they were trained on, and load with `weights_only=True`.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import torch
from torch import nn

from src.core.labels import MUSCLES
from src.data.atomic import LoadError, fit_checkpoint, load_torch, require_finite, write_bytes


# --- networks ------------------------------------------------------------------------------------
class VoltagePredictor(nn.Module):
    """3 × (conv–BatchNorm–ReLU–MaxPool) → adaptive average pool → 2 FC layers with dropout → 3 outputs.

    Inputs larger than `input_size` are first area-averaged down to it: a 96 px patch at 32 px keeps
    every muscle several pixels wide as soft masks and costs a ninth of the compute on a CPU, and with
    5 × 5 kernels the last block sees the whole patch, so the pooled features can compare the
    muscles' lengths and widths instead of only counting pixels.
    """

    def __init__(self, in_channels: int = 9, channels: tuple[int, ...] = (32, 64, 128), hidden: int = 128,
                 dropout: float = 0.3, input_size: int | None = None, kernel: int = 3) -> None:
        super().__init__()
        self.input_size = input_size
        layers, c_in = [], in_channels
        for c in channels:
            layers += [nn.Conv2d(c_in, c, kernel, padding=kernel // 2, bias=False), nn.BatchNorm2d(c),
                       nn.ReLU(inplace=True), nn.MaxPool2d(2)]
            c_in = c
        self.encoder = nn.Sequential(*layers, nn.AdaptiveAvgPool2d(1), nn.Flatten())
        self.head = nn.Sequential(nn.Linear(c_in, hidden), nn.ReLU(inplace=True), nn.Dropout(dropout),
                                  nn.Linear(hidden, 3))
        self.to(memory_format=torch.channels_last)  # NHWC: oneDNN's fast layout for these convolutions on a CPU

    def pool(self, x: torch.Tensor) -> torch.Tensor:
        """Float maps (B, C, S, S) area-averaged to the input size; a training set is pooled once with this."""
        if self.input_size and x.shape[-1] != self.input_size:
            return nn.functional.adaptive_avg_pool2d(x.float(), self.input_size)
        return x.float()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.encoder(self.pool(x).contiguous(memory_format=torch.channels_last)))


def _double_conv(c_in: int, c_out: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, padding=1, bias=False), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True),
        nn.Conv2d(c_out, c_out, 3, padding=1, bias=False), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True),
    )


class LightUNet(nn.Module):
    """A three-level U-Net: 5 channels in, one logit map out."""

    def __init__(self, in_channels: int = 5, base: int = 16) -> None:
        super().__init__()
        self.enc1, self.enc2 = _double_conv(in_channels, base), _double_conv(base, 2 * base)
        self.mid = _double_conv(2 * base, 4 * base)
        self.up2, self.dec2 = nn.ConvTranspose2d(4 * base, 2 * base, 2, stride=2), _double_conv(4 * base, 2 * base)
        self.up1, self.dec1 = nn.ConvTranspose2d(2 * base, base, 2, stride=2), _double_conv(2 * base, base)
        self.out = nn.Conv2d(base, 1, 1)
        self.pool = nn.MaxPool2d(2)
        self.to(memory_format=torch.channels_last)  # NHWC: oneDNN's fast layout for these convolutions on a CPU

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        e1 = self.enc1(x.contiguous(memory_format=torch.channels_last))
        e2 = self.enc2(self.pool(e1))
        m = self.mid(self.pool(e2))
        d2 = self.dec2(torch.cat([self.up2(m), e2], 1))
        d1 = self.dec1(torch.cat([self.up1(d2), e1], 1))
        return self.out(d1)[:, 0]


class Reconstructor(nn.Module):
    """One light U-Net per missing channel (index 0 L, 1 C, 2 R).

    Three small models rather than one with the missing index as an extra input: each keeps the
    paper's 5-channel input exactly, and each only has to learn one geometric relation.
    """

    def __init__(self, base: int = 16) -> None:
        super().__init__()
        self.nets = nn.ModuleList([LightUNet(5, base) for _ in MUSCLES])

    def forward(self, x: torch.Tensor, missing: int) -> torch.Tensor:
        return self.nets[missing](x)


# --- input tensors -------------------------------------------------------------------------------
def voltage_map(volts: torch.Tensor, v_max: float, size: int) -> torch.Tensor:
    """(B, 3) volts → (B, 3, S, S): each channel filled with v / V_max of its muscle."""
    return (volts / v_max)[:, :, None, None].expand(-1, -1, size, size)


def controller_input(current: torch.Tensor, target: torch.Tensor, volts: torch.Tensor, v_max: float) -> torch.Tensor:
    """(B, 9, S, S) float: current L/C/R, target L/C/R, voltage map L/C/R."""
    size = current.shape[-1]
    return torch.cat([current.float(), target.float(), voltage_map(volts.float(), v_max, size)], 1)


def reconstructor_input(masks: torch.Tensor, volts: torch.Tensor, missing: int, v_max: float) -> torch.Tensor:
    """(B, 5, S, S): the two channels other than `missing`, then the voltage map."""
    present = [c for c in range(3) if c != missing]
    return torch.cat([masks[:, present].float(), voltage_map(volts.float(), v_max, masks.shape[-1])], 1)


# --- checkpoints ---------------------------------------------------------------------------------
def save_checkpoint(path: str | Path, model: nn.Module, meta: dict, extra: dict | None = None) -> None:
    buf = io.BytesIO()
    torch.save({"meta": meta, "state_dict": model.state_dict(), **(extra or {})}, buf)
    write_bytes(path, buf.getvalue())


def _load(path: str | Path, kind: str, device: str | torch.device) -> dict:
    """A checkpoint of `kind` whose weights are all finite; every failure names the file, in one line."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: {kind} checkpoint not found (run `dvc repro` to train it)")
    ckpt = load_torch(path, f"{kind} checkpoint", device)
    meta = ckpt.get("meta")
    if not isinstance(meta, dict) or meta.get("kind") != kind:
        found = meta.get("kind") if isinstance(meta, dict) else None
        raise LoadError(f"{path}: not a {kind} checkpoint (meta.kind = {found!r})")
    if not isinstance(ckpt.get("state_dict"), dict):
        raise LoadError(f"{path}: {kind} checkpoint has no state_dict")
    require_finite(path, f"{kind} checkpoint", ckpt["state_dict"])  # NaN volts would hold the robot where it is
    return ckpt


def build_predictor(meta: dict) -> VoltagePredictor:
    """The network a checkpoint's meta describes: 2 × mask channels (current, target) + 3 voltage channels."""
    arch = meta["arch"]
    return VoltagePredictor(2 * int(meta.get("mask_channels", 3)) + 3, tuple(arch["channels"]), int(arch["hidden"]),
                            float(arch["dropout"]), arch.get("input_size"), int(arch.get("kernel", 3)))


class VoltageEstimator:
    """A trained voltage predictor at run time: masks and volts in, v̂ per module out (one batched pass). The control
    law that turns v̂ into a command is the controller's (src/control/law.py)."""

    def __init__(self, model: VoltagePredictor, meta: dict, device: str | torch.device = "cpu") -> None:
        self.model, self.meta, self.device = model.to(device).eval(), meta, torch.device(device)
        self.v_max = float(meta["v_max"])
        self.gain = float(meta["gain"])
        self.patch_size = int(meta["patch"]["size"])

    @classmethod
    def load(cls, path: str | Path, device: str | torch.device = "cpu") -> VoltageEstimator:
        ckpt = _load(path, "controller", device)

        def make() -> VoltageEstimator:
            model = build_predictor(ckpt["meta"])
            model.load_state_dict(ckpt["state_dict"])
            return cls(model, ckpt["meta"], device)

        return fit_checkpoint(path, "controller checkpoint", make)

    @torch.inference_mode()
    def estimate(self, current: np.ndarray, target: np.ndarray, volts: np.ndarray) -> np.ndarray:
        """v̂ per module: (N, 3) volts from masks (N, 3, S, S) and current volts (N, 3)."""
        v = torch.as_tensor(np.asarray(volts, np.float32), device=self.device)
        x = controller_input(torch.as_tensor(current, device=self.device), torch.as_tensor(target, device=self.device),
                             v, self.v_max)
        out = self.model(x) * self.v_max
        if self.meta.get("predicts", "absolute") == "delta":
            out = v + out
        return out.cpu().numpy().astype(float)


class MaskFiller:
    """Run-time reconstructor: fills a patch's single missing channel from the other two and the volts."""

    def __init__(self, model: Reconstructor, meta: dict, device: str | torch.device = "cpu") -> None:
        self.model, self.meta, self.device = model.to(device).eval(), meta, torch.device(device)
        self.v_max = float(meta["v_max"])

    @classmethod
    def load(cls, path: str | Path, device: str | torch.device = "cpu") -> MaskFiller:
        ckpt = _load(path, "reconstructor", device)

        def make() -> MaskFiller:
            model = Reconstructor(int(ckpt["meta"]["arch"]["base"]))
            model.load_state_dict(ckpt["state_dict"])
            return cls(model, ckpt["meta"], device)

        return fit_checkpoint(path, "reconstructor checkpoint", make)

    @torch.inference_mode()
    def fill(self, masks: np.ndarray, found: np.ndarray, volts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Masks (N, 3, S, S) with each module's one missing channel reconstructed; returns (masks, filled)."""
        masks, found = np.array(masks, bool), np.asarray(found, bool)
        filled = np.zeros_like(found)
        for missing in range(3):
            rows = np.nonzero(~found[:, missing] & (found.sum(1) == 2))[0]
            if len(rows) == 0:
                continue
            x = reconstructor_input(torch.as_tensor(masks[rows], device=self.device),
                                    torch.as_tensor(np.asarray(volts, np.float32)[rows], device=self.device),
                                    missing, self.v_max)
            masks[rows, missing] = (torch.sigmoid(self.model(x, missing)) > 0.5).cpu().numpy()
            filled[rows, missing] = True
        return masks, filled
