"""Figures (matplotlib, no display): mean ± std curves, final-error bars, overlay grids."""

from __future__ import annotations

import io
from pathlib import Path

import matplotlib
import matplotlib.ticker

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from src.data.atomic import write_bytes  # noqa: E402


def _save(fig, path: str | Path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    write_bytes(path, buf.getvalue())
    return Path(path)


def plot_curves(path: str | Path, curves: dict[str, dict], title: str, ylabel: str = "normalized MSE",
                reference: float | None = None, reference_label: str = "") -> Path:
    """One line per label, shaded ± std; `curves[label]` has `mean`, `std` (per step) and `runs`."""
    fig, ax = plt.subplots(figsize=(6.0, 3.8))
    for label, c in curves.items():
        mean, std = np.asarray(c["mean"], float), np.asarray(c["std"], float)
        steps = np.arange(len(mean))
        (line,) = ax.plot(steps, mean, marker="o", ms=3, label=f"{label} ({c['runs']})")
        ax.fill_between(steps, mean - std, mean + std, color=line.get_color(), alpha=0.18)
    if reference is not None:
        ax.axhline(reference, color="k", ls="--", lw=0.8, label=reference_label)
    ax.xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(integer=True))
    ax.set_xlabel("control step")
    ax.set_ylabel(ylabel)
    ax.set_ylim(bottom=0)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    return _save(fig, path)


def plot_bars(path: str | Path, groups: dict[str, dict[int, tuple[float, float]]], title: str,
              ylabel: str = "final normalized MSE") -> Path:
    """Grouped bars: x = module count, one bar (mean, std error bar) per label."""
    ns = sorted({n for g in groups.values() for n in g})
    fig, ax = plt.subplots(figsize=(6.0, 3.6))
    width = 0.8 / max(len(groups), 1)
    for i, (label, values) in enumerate(groups.items()):
        x = np.arange(len(ns)) + (i - (len(groups) - 1) / 2) * width
        mean = [values.get(n, (np.nan, 0))[0] for n in ns]
        std = [values.get(n, (np.nan, 0))[1] for n in ns]
        ax.bar(x, mean, width, yerr=std, capsize=3, label=label)
    ax.set_xticks(np.arange(len(ns)), [f"N={n}" for n in ns])
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def overlay_grid(path: str | Path, cells: list[list[np.ndarray | None]], row_labels: list[str],
                 col_labels: list[str], title: str, notes: list[list[str]] | None = None) -> Path:
    """Images in a grid (None leaves a cell empty), rows and columns labelled; `notes` are written in red
    under a cell (e.g. why a run failed)."""
    rows, cols = len(cells), max(len(r) for r in cells)
    fig, axes = plt.subplots(rows, cols, figsize=(1.6 * cols, 2.2 * rows), squeeze=False)
    for i in range(rows):
        for j in range(cols):
            ax = axes[i][j]
            ax.set_xticks([])
            ax.set_yticks([])
            img = cells[i][j] if j < len(cells[i]) else None
            note = notes[i][j] if notes and j < len(notes[i]) else ""
            if img is not None:
                ax.imshow(img)
            elif not note:
                ax.axis("off")
            if note:
                ax.text(0.5, 0.02, note, transform=ax.transAxes, ha="center", va="bottom", fontsize=6, color="red",
                        wrap=True)
            if i == 0:
                ax.set_title(col_labels[j], fontsize=8)
            if j == 0:
                ax.set_ylabel(row_labels[i], fontsize=8)
    fig.suptitle(title, fontsize=10)
    return _save(fig, path)


def plot_tip_turns(path: str | Path, tips: dict[str, dict[int, np.ndarray]], reference: str) -> Path:
    """Histograms of the tip module's turn per module count (columns): in depth (top row) and in the image plane
    (bottom row); `tips[set][n]` is (chains, 2) degrees. The `reference` set filled, the others outlined."""
    ns = sorted({n for per_n in tips.values() for n in per_n})
    fig, axes = plt.subplots(2, len(ns), figsize=(2.4 * len(ns), 4.6), squeeze=False, sharex=True)
    bins = np.arange(-90, 91, 7.5)
    for col, n in enumerate(ns):
        for row, what in enumerate(("depth", "in-plane")):
            ax = axes[row, col]
            for name, per_n in tips.items():
                values = per_n.get(n)
                if values is None or not len(values):
                    continue
                kw = {"color": "0.7", "label": name} if name == reference else {"histtype": "step", "lw": 1.4,
                                                                                 "label": name}
                ax.hist(values[:, row], bins=bins, density=True, **kw)
            ax.set_yticks([])
            if row == 0:
                ax.set_title(f"N = {n}")
            if col == 0:
                ax.set_ylabel(f"tip {what} turn")
            if row == 1:
                ax.set_xlabel("degrees")
    fig.legend(*axes[0, -1].get_legend_handles_labels(), loc="lower center", ncol=len(tips), fontsize=7,
               bbox_to_anchor=(0.5, -0.04))
    fig.suptitle("How far the tip module turns: depth > 0 away from the front camera", fontsize=9)
    return _save(fig, path)
