"""The report's figures from the run summaries: labelled mean curves, overlay grids, and their links."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from src.data.atomic import read_png
from src.experiments import metrics as M
from src.experiments import plots
from src.experiments.metrics import is_random


def curves_for(exp: dict, keep: Callable[[str, int], str | None]) -> dict[str, dict]:
    """Mean ± std curves of the finished runs whose (series, N) `keep` accepts, labelled."""
    out = {}
    for (series, n), c in M.mean_curves(exp["runs"]).items():
        label = keep(series, n)
        if label:
            out[label] = c
    return out


def _crop_box(images: list[np.ndarray], pad: int = 12) -> tuple[int, int, int, int]:
    """The box around every non-white pixel of `images` (they share one size)."""
    ink = np.zeros(images[0].shape[:2], bool)
    for img in images:
        ink |= img.min(-1) < 250
    ys, xs = np.nonzero(ink)
    if len(ys) == 0:
        return 0, 0, images[0].shape[0], images[0].shape[1]
    h, w = ink.shape
    return max(ys.min() - pad, 0), max(xs.min() - pad, 0), min(ys.max() + pad, h), min(xs.max() + pad, w)


def _run_note(run: dict | None) -> str:
    """Why a grid cell has no final overlay: the run failed or stopped."""
    if run is None or run["status"] == "finished":
        return ""
    return "target miscounted" if run["error"].startswith("target") else f"{run['status']} at step {run['steps_done']}"


def overlay_figure(path: Path, exp: dict, rows: list[tuple[str, Callable[[dict], bool]]],
                   which: str = "final") -> Path | None:
    """A grid of overlays: one row per (label, predicate on a run summary), one column per posture."""
    present = {r["posture"] for r in exp["runs"] if not is_random(r["posture"])}  # the named ones: a readable grid
    postures = [p for p in exp["metrics"].get("postures", []) if p in present] or sorted(present)
    cells, labels, notes = [], [], []
    for label, pred in rows:
        row, why = [], []
        for posture in postures:
            run = next((r for r in exp["runs"] if pred(r) and r["posture"] == posture), None)
            png = exp["dir"] / "runs" / run["run"] / f"overlay_{which}.png" if run else None
            row.append(read_png(png) if png is not None and png.is_file() else None)
            why.append(_run_note(run))
        if any(img is not None for img in row) or any(why):
            shown = [img for img in row if img is not None]
            y0, x0, y1, x1 = _crop_box(shown) if shown else (0, 0, 1, 1)
            cells.append([None if img is None else img[y0:y1, x0:x1] for img in row])
            labels.append(label)
            notes.append(why)
    if not cells:
        return None
    return plots.overlay_grid(path, cells, labels, postures, f"{exp['metrics']['title']}: {which} step "
                                                            f"(target red, actual blue)", notes)


def figure_link(path: Path | None, md_dir: Path, alt: str) -> str:
    """A markdown image, relative to the document when it can be; says so when there is no figure."""
    if path is None:
        return f"*({alt}: no finished runs)*"
    return f"![{alt}]({path.relative_to(md_dir).as_posix() if path.is_relative_to(md_dir) else path})"
