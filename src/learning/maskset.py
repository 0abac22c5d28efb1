"""(3-channel mask, voltage) pair sets, stored bit-packed with the preprocessing that made them.

One `.npz` per set: `masks` (N, 3, S, S/8) packed bits, `volts` (N, 3), `base` (N,) index of the
grid sample each pair comes from (augmented copies share it; splits are made on it), `ids`, and a
JSON `meta` (patch config, channel order, V_max, how the set was made). Every checkpoint trained on a
set copies its `meta`, so nothing has to be kept in sync by hand.
"""

from __future__ import annotations

import io
import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from src.core.labels import MUSCLES
from src.data.atomic import LoadError, first_line, write_bytes


@dataclass
class MaskSet:
    masks: np.ndarray  # (N, 3, S, S) bool
    volts: np.ndarray  # (N, 3) float32
    base: np.ndarray  # (N,) int
    ids: list[str]
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.masks)
        if not (len(self.volts) == len(self.base) == len(self.ids) == n):
            raise ValueError(f"mask set: {n} masks but {len(self.volts)} volts, {len(self.base)} bases, "
                             f"{len(self.ids)} ids")
        self.meta.setdefault("channel_order", list(MUSCLES))

    @property
    def size(self) -> int:
        return int(self.masks.shape[-1])

    def __len__(self) -> int:
        return len(self.masks)


def save_maskset(path: str | Path, s: MaskSet) -> None:
    if s.size % 8:
        raise ValueError(f"patch size {s.size} must be a multiple of 8 to bit-pack")
    buf = io.BytesIO()
    np.savez(buf, masks=np.packbits(s.masks.astype(bool), axis=-1), volts=s.volts.astype(np.float32),
             base=s.base.astype(np.int32), ids=np.array(s.ids), meta=np.array(json.dumps(s.meta, sort_keys=True)))
    write_bytes(path, buf.getvalue())


def load_maskset(path: str | Path, unpack: bool = True) -> MaskSet:
    """Load a set; with `unpack=False` masks stay packed (N, 3, S, S/8) uint8 for batch-wise unpacking."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: mask set not found (run `dvc repro` to build it)")
    try:
        with np.load(path, allow_pickle=False) as z:
            packed = z["masks"]
            masks = np.unpackbits(packed, axis=-1).astype(bool) if unpack else packed
            return MaskSet(masks, z["volts"], z["base"], z["ids"].tolist(), json.loads(str(z["meta"])))
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as e:  # truncated, foreign, incomplete
        raise LoadError(f"{path}: not a mask set ({first_line(e)})") from e


def unpack(packed: np.ndarray) -> np.ndarray:
    return np.unpackbits(packed, axis=-1).astype(bool)
