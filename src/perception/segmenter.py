"""One Mask R-CNN factory for both segmenters (modules; left/center/right muscles).

Two backbones by config:
  resnet18_fpn_slim  the CPU-sized default: ResNet18 + 128-channel FPN on C2–C5, GroupNorm (trained
                     from scratch, so no frozen BatchNorm), slim heads, few proposals.
  resnet50_fpn       torchvision's standard model, the paper's Detectron2 equivalent; starts from
                     COCO weights when a local copy exists (`coco_weights` path or the torch hub
                     cache), otherwise from scratch, and says which.

A checkpoint carries everything needed to rebuild and feed the model (architecture, class names,
input size, normalization, and the caller's preprocessing), and loads with `weights_only=True`.
"""

from __future__ import annotations

import io
import logging
import time
from pathlib import Path
from typing import Any

import torch
import torchvision
from torch import nn
from torchvision.models.detection import MaskRCNN
from torchvision.models.detection.anchor_utils import AnchorGenerator
from torchvision.models.detection.backbone_utils import BackboneWithFPN
from torchvision.models.detection.faster_rcnn import FastRCNNPredictor, TwoMLPHead
from torchvision.models.detection.mask_rcnn import MaskRCNNHeads, MaskRCNNPredictor
from torchvision.ops.feature_pyramid_network import LastLevelMaxPool

from src.core.training import autocast, resolve_precision
from src.data.atomic import LoadError, first_line, fit_checkpoint, load_torch, require_finite, write_bytes

log = logging.getLogger(__name__)

COCO_FILE = "maskrcnn_resnet50_fpn_coco-bf2d0c1e.pth"
ARCHS = ("resnet18_fpn_slim", "resnet50_fpn")


def _group_norm(channels: int) -> nn.GroupNorm:
    return nn.GroupNorm(min(32, channels // 4), channels)


def _slim_resnet18_fpn(cfg: dict) -> MaskRCNN:
    fpn = int(cfg.get("fpn_channels", 128))
    body = torchvision.models.resnet18(weights=None, norm_layer=_group_norm)
    backbone = BackboneWithFPN(
        body, {"layer1": "0", "layer2": "1", "layer3": "2", "layer4": "3"}, [64, 128, 256, 512],
        fpn, extra_blocks=LastLevelMaxPool(),
    )
    sizes = tuple((int(s),) for s in cfg["anchor_sizes"])
    ratios = (tuple(float(r) for r in cfg["anchor_ratios"]),) * len(sizes)
    anchors = AnchorGenerator(sizes, ratios)
    box_dim = int(cfg.get("box_head_dim", 256))
    mask_dim = int(cfg.get("mask_head_dim", 128))
    return MaskRCNN(
        backbone,
        num_classes=None,
        rpn_anchor_generator=anchors,
        rpn_head=torchvision.models.detection.rpn.RPNHead(fpn, anchors.num_anchors_per_location()[0]),
        box_head=TwoMLPHead(fpn * 7 * 7, box_dim),
        box_predictor=FastRCNNPredictor(box_dim, len(cfg["classes"]) + 1),
        mask_head=MaskRCNNHeads(fpn, [mask_dim, mask_dim], 1),
        mask_predictor=MaskRCNNPredictor(mask_dim, mask_dim, len(cfg["classes"]) + 1),
        **_detector_kwargs(cfg),
    )


def _detector_kwargs(cfg: dict) -> dict:
    return {
        "min_size": int(cfg["min_size"]), "max_size": int(cfg["max_size"]),
        "image_mean": list(cfg["image_mean"]), "image_std": list(cfg["image_std"]),
        "rpn_pre_nms_top_n_train": 600, "rpn_post_nms_top_n_train": 300,
        "rpn_pre_nms_top_n_test": 300, "rpn_post_nms_top_n_test": 100,
        "rpn_batch_size_per_image": 128, "box_batch_size_per_image": 64,
        "box_detections_per_img": int(cfg.get("max_detections", 10)),
        "box_score_thresh": 0.05,
    }


def coco_weights_path(cfg: dict) -> Path | None:
    """A local COCO checkpoint: the configured path, else torchvision's hub cache; None if neither."""
    candidates = [Path(cfg["coco_weights"]).expanduser()] if cfg.get("coco_weights") else []
    candidates.append(Path(torch.hub.get_dir()) / "checkpoints" / COCO_FILE)
    return next((p for p in candidates if p.is_file()), None)


def _resnet50_fpn(cfg: dict, initialize: bool) -> MaskRCNN:
    model = torchvision.models.detection.maskrcnn_resnet50_fpn(
        weights=None, weights_backbone=None, num_classes=91, **_detector_kwargs(cfg))
    if initialize:
        path = coco_weights_path(cfg)
        if path is None:
            log.warning("resnet50_fpn: no local COCO weights (looked in %s); training from scratch",
                        cfg.get("coco_weights") or torch.hub.get_dir())
        else:
            state = load_torch(path, "COCO weights")
            try:
                model.load_state_dict(state)
            except RuntimeError as e:
                raise LoadError(f"{path}: COCO weights do not fit maskrcnn_resnet50_fpn ({first_line(e)})") from e
            log.info("resnet50_fpn: initialized from COCO weights %s", path)
    n = len(cfg["classes"]) + 1
    model.roi_heads.box_predictor = FastRCNNPredictor(model.roi_heads.box_predictor.cls_score.in_features, n)
    model.roi_heads.mask_predictor = MaskRCNNPredictor(256, 256, n)
    return model


def build_segmenter(cfg: dict, initialize: bool = True) -> MaskRCNN:
    """A Mask R-CNN for `cfg['classes']` (background excluded). `initialize` loads COCO weights if any."""
    arch = cfg["arch"]
    if arch == "resnet18_fpn_slim":
        return _slim_resnet18_fpn(cfg)
    if arch == "resnet50_fpn":
        return _resnet50_fpn(cfg, initialize)
    raise ValueError(f"segmenter arch {arch!r} unknown (choose from {ARCHS})")


# --- checkpoints -----------------------------------------------------------------------------
def save_segmenter(path: str | Path, model: MaskRCNN, cfg: dict, extra: dict[str, Any] | None = None) -> None:
    """Weights plus the config that rebuilds and feeds them (classes, sizes, normalization, preprocessing)."""
    buf = io.BytesIO()
    torch.save({"config": cfg, "state_dict": model.state_dict(), **(extra or {})}, buf)
    write_bytes(path, buf.getvalue())


def bf16_backbone(model: MaskRCNN) -> MaskRCNN:
    """Run the model's backbone, most of its compute, under bf16 autocast and hand its features to the heads in
    fp32. With the heads in bf16 too, boxes would be decoded in bf16, which rounds a 400 px coordinate to 2 px.
    Forward hooks, so the weights keep their names."""
    def enter(module: nn.Module, args: tuple) -> None:
        module._autocast = autocast("bf16", args[0].device)
        module._autocast.__enter__()

    def leave(module: nn.Module, args: tuple, features: dict | None) -> dict | None:
        module.__dict__.pop("_autocast").__exit__(None, None, None)
        return None if features is None else {k: v.float() for k, v in features.items()}

    model.backbone.register_forward_pre_hook(enter)
    model.backbone.register_forward_hook(leave, always_call=True)  # leaves autocast on an exception too
    return model


def load_segmenter(path: str | Path, device: str | torch.device = "cpu") -> tuple[MaskRCNN, dict]:
    """The model in eval mode, its convolution weights channels-last, its backbone under bf16 where its config's
    `inference_precision` says so and the hardware has bf16, and its config; `weights_only=True`, so a checkpoint
    cannot run code."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: segmenter checkpoint not found (run `dvc repro` to train it)")
    ckpt = load_torch(path, "segmenter checkpoint", device)
    if not isinstance(ckpt.get("config"), dict) or not isinstance(ckpt.get("state_dict"), dict):
        raise LoadError(f"{path}: not a segmenter checkpoint (needs 'config' and 'state_dict')")
    require_finite(path, "segmenter checkpoint", ckpt["state_dict"])  # NaN scores would find no module

    def make() -> MaskRCNN:
        model = build_segmenter(ckpt["config"], initialize=False)
        model.load_state_dict(ckpt["state_dict"])
        return model

    model = fit_checkpoint(path, "segmenter checkpoint", make).to(device).eval()
    if resolve_precision(ckpt["config"].get("inference_precision", "fp32"), torch.device(device)) == "bf16":
        bf16_backbone(model)
    # NHWC weights let oneDNN skip a layout conversion per convolution: faster perception on a CPU, the same
    # detections (src/bench/perception.py measures it)
    return model.to(memory_format=torch.channels_last), ckpt["config"]


def default_device() -> torch.device:
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def ran_on(started: float) -> dict:
    """What a stage's report says of its run: the device it used and the seconds since `started` (perf_counter)."""
    return {"device": str(default_device()), "seconds": round(time.perf_counter() - started, 1)}
