"""Writes that are either complete or absent (write to a temporary sibling, fsync, rename), and reads whose
errors name the file.

A write that fails raises `WriteError` naming the file it was for (not the temporary sibling); a read that
fails raises `LoadError` naming the file and what it was read as, in one line.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import cv2
import numpy as np

T = TypeVar("T")


class WriteError(OSError):
    """A file could not be written; the message names it."""


class LoadError(ValueError):
    """A file could not be read as what it should be; the message names it (one line)."""


def first_line(error: BaseException) -> str:
    """`Type: message` on one line: library errors (torch's unpickler, zip reader) run to many."""
    lines = str(error).strip().splitlines()
    return f"{type(error).__name__}: {lines[0]}" if lines else type(error).__name__


def write_bytes(path: str | Path, data: bytes) -> None:
    path = Path(path)
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; a lab's other users must read results too
        os.replace(tmp, path)
        tmp = None
    except OSError as e:
        other = None if e.filename is None else Path(os.fsdecode(e.filename))
        own = other is None or other == path or (other.parent == path.parent  # or its temporary sibling
                                                  and other.name.startswith(f".{path.name}."))
        raise WriteError(f"{path}: could not write ({e.strerror or first_line(e)}"
                         f"{'' if own else f': {e.filename}'})") from e
    finally:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def require_folder(path: str | Path) -> None:
    """Refuse (`WriteError`) an output whose folder does not exist: for a command that checks before its work
    (`write_bytes` itself makes missing folders)."""
    if not Path(path).parent.is_dir():
        raise WriteError(f"{path}: folder {Path(path).parent} does not exist")


def write_text(path: str | Path, text: str) -> None:
    write_bytes(path, text.encode())


def write_json(path: str | Path, obj: object, indent: int | None = 2) -> None:
    write_text(path, json.dumps(obj, indent=indent) + "\n")


def write_image(path: str | Path, image: np.ndarray) -> None:
    """RGB (H, W, 3) or single-channel (H, W) uint8 image, in the format its suffix names (as cv2.imwrite would
    choose, but checked: imwrite returns False where this raises)."""
    suffix = Path(path).suffix.lower()
    img = cv2.cvtColor(image, cv2.COLOR_RGB2BGR) if image.ndim == 3 else image
    try:
        ok, buf = cv2.imencode(suffix, img)
    except cv2.error as e:
        raise WriteError(f"{path}: no image format for the suffix {suffix!r} (.png, .jpg, ...)") from e
    if not ok:
        raise WriteError(f"{path}: {suffix} encoding failed")
    write_bytes(path, buf.tobytes())


def write_png(path: str | Path, image: np.ndarray) -> None:
    """RGB (H, W, 3) or single-channel (H, W) uint8 image as PNG."""
    img = cv2.cvtColor(image, cv2.COLOR_RGB2BGR) if image.ndim == 3 else image
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise WriteError(f"{path}: PNG encoding failed")
    write_bytes(path, buf.tobytes())


def read_png(path: str | Path, rgb: bool = True) -> np.ndarray:
    """Read a PNG written by `write_png` (RGB, or unchanged for label maps); errors name the file."""
    flag = cv2.IMREAD_COLOR if rgb else cv2.IMREAD_UNCHANGED
    img = cv2.imread(str(path), flag)
    if img is None:
        raise OSError(f"{path}: missing or not a readable image")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB) if rgb else img


def read_json(path: str | Path, what: str) -> Any:
    """A JSON file; a missing, unreadable or malformed one raises `LoadError` naming it as `what`."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise LoadError(f"{path}: cannot read the {what} ({first_line(e)})") from e


def load_torch(path: str | Path, what: str, device: Any = "cpu") -> dict:
    """`torch.load(weights_only=True)` of a checkpoint that must be a dict; a truncated, empty or foreign file
    raises `LoadError` naming it as `what` (the caller checks that it exists, with its own hint)."""
    import torch

    path = Path(path)
    try:
        ckpt = torch.load(path, map_location=device, weights_only=True)
    except Exception as e:  # zip reader, unpickler, EOF: each says only what broke, not in which file
        raise LoadError(f"{path}: {what} is truncated or not a checkpoint ({first_line(e)})") from e
    if not isinstance(ckpt, dict):
        raise LoadError(f"{path}: {what} holds a {type(ckpt).__name__}, not a checkpoint's dict")
    return ckpt


def require_finite(path: str | Path, what: str, state: dict) -> None:
    """Refuse (`LoadError`) a state dict with NaN or inf weights (a diverged training): its outputs would be NaN."""
    import torch

    bad = [name for name, t in state.items() if isinstance(t, torch.Tensor) and t.is_floating_point()
           and not bool(torch.isfinite(t).all())]
    if bad:
        raise LoadError(f"{path}: {what} holds non-finite weights ({len(bad)} tensors, first {bad[0]}); retrain it")


def fit_checkpoint(path: str | Path, what: str, make: Callable[[], T]) -> T:
    """`make()`, which builds the network a checkpoint describes and loads its state; a description or state that
    does not fit raises `LoadError` naming the file."""
    try:
        return make()
    except (KeyError, TypeError, ValueError, RuntimeError) as e:
        raise LoadError(f"{path}: {what} does not fit its network ({first_line(e)})") from e

