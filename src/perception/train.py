"""Training and COCO evaluation of a segmenter, in the plain style of torchvision's detection references.

The dataset reads the COCO JSON of the conversion stage. Augmentation is paired (image and instance
masks move together): horizontal flip that swaps the mirrored labels (left ↔ right), a small affine,
brightness/contrast/hue jitter and sensor noise. AdamW with linear warm-up and cosine decay,
gradient clipping, checkpoints that resume, and COCO bbox/segm AP on a val split at the end.
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Callable
from pathlib import Path

import albumentations as A
import cv2
import numpy as np
import torch
from pycocotools import mask as mask_utils
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval
from tqdm import tqdm

from src.core.training import config_fingerprint, load_resume, report, resume_state, run_steps, warmup_cosine
from src.data.atomic import read_png
from src.perception.segmenter import build_segmenter, load_segmenter, save_segmenter

MIN_INSTANCE_PX = 8


class CocoInstances(torch.utils.data.Dataset):
    """Images and instance masks of a COCO file; categories mapped to 1..K in `classes` order."""

    def __init__(self, coco_json: str | Path, classes: list[str], augment: bool = False,
                 flip_swap: dict[str, str] | None = None, seed: int = 0) -> None:
        self.path = Path(coco_json)
        self.coco = load_coco(self.path)
        info = self.coco.dataset.get("info", {})
        self.image_root = (self.path.parent / info.get("image_root", ".")).resolve()
        self.ids = sorted(self.coco.getImgIds())
        by_name = {c["name"]: c["id"] for c in self.coco.loadCats(self.coco.getCatIds())}
        missing = [c for c in classes if c not in by_name]
        if missing:
            raise ValueError(f"{self.path}: categories {missing} not in the COCO file ({sorted(by_name)})")
        self.label_of = {by_name[c]: i + 1 for i, c in enumerate(classes)}
        swap = flip_swap or {}
        self.flip_label = np.arange(len(classes) + 1)
        for a, b in swap.items():
            self.flip_label[classes.index(a) + 1] = classes.index(b) + 1
        self.augment = augment
        self.rng = np.random.default_rng(seed)
        self.photometric = A.Compose([
            A.Affine(scale=(0.9, 1.1), translate_percent=(-0.04, 0.04), rotate=(-8, 8),
                     border_mode=cv2.BORDER_REPLICATE, fill_mask=0, p=0.7),
            A.RandomBrightnessContrast(brightness_limit=0.2, contrast_limit=0.2, p=0.7),
            A.HueSaturationValue(hue_shift_limit=5, sat_shift_limit=15, val_shift_limit=10, p=0.5),
            A.GaussNoise(std_range=(0.005, 0.03), p=0.4),
        ], seed=seed)

    def __len__(self) -> int:
        return len(self.ids)

    def load(self, index: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Image (H, W, 3) uint8, masks (K, H, W) uint8, labels (K,) int64 — before augmentation."""
        info = self.coco.loadImgs(self.ids[index])[0]
        image = read_png(self.image_root / info["file_name"])
        anns = self.coco.loadAnns(self.coco.getAnnIds(imgIds=info["id"], iscrowd=False))
        masks = np.stack([self.coco.annToMask(a) for a in anns]) if anns else np.zeros((0,) + image.shape[:2], np.uint8)
        labels = np.array([self.label_of[a["category_id"]] for a in anns], np.int64)
        return image, masks, labels

    def __getitem__(self, index: int) -> tuple[torch.Tensor, dict]:
        image, masks, labels = self.load(index)
        if self.augment:
            if self.rng.random() < 0.5:
                image, masks, labels = image[:, ::-1].copy(), masks[:, :, ::-1].copy(), self.flip_label[labels]
            out = self.photometric(image=image, masks=list(masks))
            image = out["image"]
            masks = np.stack(out["masks"]) if len(masks) else masks
        keep = masks.reshape(len(masks), -1).sum(1) >= MIN_INSTANCE_PX
        masks, labels = masks[keep], labels[keep]
        return to_tensor(image), {"boxes": masks_to_boxes(masks), "labels": torch.as_tensor(labels),
                                  "masks": torch.as_tensor(masks, dtype=torch.uint8)}


def load_coco(path: Path) -> COCO:
    """pycocotools prints progress to stdout on load; keep stage logs readable."""
    if not path.is_file():
        raise FileNotFoundError(f"{path}: COCO file not found")
    with contextlib.redirect_stdout(io.StringIO()):
        return COCO(str(path))


def to_tensor(image: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1).float().div_(255.0)


def masks_to_boxes(masks: np.ndarray) -> torch.Tensor:
    boxes = np.zeros((len(masks), 4), np.float32)
    for i, m in enumerate(masks):
        ys, xs = np.nonzero(m)
        boxes[i] = [xs.min(), ys.min(), xs.max() + 1, ys.max() + 1]
    return torch.from_numpy(boxes)


def dataset_mean_std(ds: CocoInstances, max_images: int = 64) -> tuple[list[float], list[float]]:
    """Per-channel mean/std of the training images (in [0, 1]), the normalization the model will use."""
    idx = np.linspace(0, len(ds) - 1, min(len(ds), max_images)).astype(int)
    pix = np.concatenate([ds.load(int(i))[0].reshape(-1, 3)[::7] for i in idx]).astype(np.float64) / 255.0
    return pix.mean(0).round(5).tolist(), np.maximum(pix.std(0), 1e-3).round(5).tolist()


def _collate(batch):
    return tuple(zip(*batch, strict=True))


WARMUP_START, FINAL_LR_FRAC = 0.1, 0.05  # the rate starts at 0.1 × lr and decays to 0.05 × lr


def _loader(ds: CocoInstances, cfg: dict, start: int) -> torch.utils.data.DataLoader:
    """Batches drawn with replacement, seeded by the step they start at (a resumed run draws anew)."""
    g = torch.Generator().manual_seed(int(cfg["seed"]) + start)
    return torch.utils.data.DataLoader(
        ds, batch_size=int(cfg["batch_size"]), sampler=torch.utils.data.RandomSampler(ds, replacement=True,
        num_samples=10**9, generator=g), collate_fn=_collate, num_workers=int(cfg.get("workers", 0)),
    )


def train_segmenter(
    cfg: dict,
    train_json: str | Path,
    out: str | Path,
    resume_path: str | Path | None = None,
    on_step: Callable[[int, dict], None] | None = None,
    device: torch.device | str = "cpu",
) -> dict:
    """Train a segmenter for `cfg['iterations']` steps; saves the checkpoint to `out`.

    `resume_path` holds the optimizer state every `checkpoint_every` steps; a rerun with the same
    config and data continues from it. Returns the loss history and timing.
    """
    torch.manual_seed(int(cfg["seed"]))
    train_json, out = Path(train_json), Path(out)
    ds = CocoInstances(train_json, cfg["classes"], augment=True, flip_swap=cfg.get("flip_swap"), seed=int(cfg["seed"]))
    if len(ds) == 0:
        raise ValueError(f"{train_json}: no training images")
    cfg = dict(cfg)
    if cfg.get("image_mean") is None:
        cfg["image_mean"], cfg["image_std"] = dataset_mean_std(ds)
    model = build_segmenter(cfg).to(device)
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=float(cfg["lr"]), weight_decay=float(cfg.get("weight_decay", 1e-4)))
    total, warmup, base_lr = int(cfg["iterations"]), int(cfg["warmup"]), float(cfg["lr"])
    fingerprint = config_fingerprint(cfg, train_json)
    resume_path = Path(resume_path) if resume_path else None
    start, history = load_resume(resume_path, fingerprint, model, opt, out.name, device)
    batches = iter(_loader(ds, cfg, start))
    model.train()

    def step(i: int, batch: tuple) -> dict:
        images = [im.to(device) for im in batch[0]]
        targets = [{k: v.to(device) for k, v in t.items()} for t in batch[1]]
        losses = model(images, targets)
        loss = sum(losses.values())
        if not torch.isfinite(loss):
            raise FloatingPointError(f"{out.name}: loss became {loss.item()} at step {i} ({losses})")
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, float(cfg.get("grad_clip", 10.0)))
        opt.step()
        record = {"step": i + 1, "loss": loss.item(), **{k: v.item() for k, v in losses.items()},
                  "lr": opt.param_groups[0]["lr"]}
        history.append(record)
        if on_step:
            on_step(i + 1, record)
        return {"loss": f"{record['loss']:.3f}"}

    def checkpoint(done: int) -> None:
        save_segmenter(resume_path, model, cfg, resume_state(opt, done, history, fingerprint))

    elapsed, load_s = run_steps(
        opt, start, total, lambda i: warmup_cosine(i, total, base_lr, FINAL_LR_FRAC, warmup, WARMUP_START),
        lambda i: next(batches), step, f"train {out.stem}",
        int(cfg["checkpoint_every"]) if resume_path else 0, checkpoint if resume_path else None)
    save_segmenter(out, model, cfg, {"history": history})
    if resume_path:
        resume_path.unlink(missing_ok=True)
    return report(history, start, total, elapsed, load_s) | {"config": cfg}


@torch.inference_mode()
def predict(model: torch.nn.Module, images: list[np.ndarray], device: torch.device | str = "cpu") -> list[dict]:
    """Detections per image: boxes (K, 4), scores (K,), labels (K,) 1-based, masks (K, H, W) probabilities."""
    model.eval()
    outs = model([to_tensor(im).to(device) for im in images])
    return [{"boxes": o["boxes"].cpu().numpy(), "scores": o["scores"].cpu().numpy(),
             "labels": o["labels"].cpu().numpy(), "masks": o["masks"][:, 0].cpu().numpy()} for o in outs]


def evaluate_coco(checkpoint: str | Path, coco_json: str | Path, device: torch.device | str = "cpu",
                  batch_size: int = 4) -> dict:
    """COCO bbox and segm AP / AP50 of a checkpoint on every image of `coco_json`."""
    model, cfg = load_segmenter(checkpoint, device)
    ds = CocoInstances(coco_json, cfg["classes"])
    if len(ds) == 0:
        raise ValueError(f"{coco_json}: no images to evaluate on")
    names = {c["id"]: c["name"] for c in ds.coco.loadCats(ds.coco.getCatIds())}
    cat_of = {i + 1: next(k for k, v in names.items() if v == c) for i, c in enumerate(cfg["classes"])}
    results = []
    for start in tqdm(range(0, len(ds), batch_size), desc=f"eval {Path(checkpoint).stem}", unit="batch"):
        ids = ds.ids[start:start + batch_size]
        images = [ds.load(i)[0] for i in range(start, start + len(ids))]
        for img_id, det in zip(ids, predict(model, images, device), strict=True):
            for box, score, label, prob in zip(det["boxes"], det["scores"], det["labels"], det["masks"], strict=True):
                rle = mask_utils.encode(np.asfortranarray((prob > 0.5).astype(np.uint8)))
                rle["counts"] = rle["counts"].decode()
                x0, y0, x1, y1 = box.tolist()
                results.append({"image_id": img_id, "category_id": cat_of[int(label)], "score": float(score),
                                "bbox": [x0, y0, x1 - x0, y1 - y0], "segmentation": rle})
    metrics = {}
    for iou_type in ("bbox", "segm"):
        if not results:
            metrics[f"{iou_type}_AP"] = metrics[f"{iou_type}_AP50"] = 0.0
            continue
        with contextlib.redirect_stdout(io.StringIO()):
            ev = COCOeval(ds.coco, ds.coco.loadRes(results), iou_type)
            ev.evaluate()
            ev.accumulate()
        print(f"{Path(checkpoint).stem} on {Path(coco_json).parent.name}/{Path(coco_json).name}, {iou_type}:")
        ev.summarize()
        metrics[f"{iou_type}_AP"] = round(float(ev.stats[0]), 4)
        metrics[f"{iou_type}_AP50"] = round(float(ev.stats[1]), 4)
    metrics["images"] = len(ds)
    return metrics
