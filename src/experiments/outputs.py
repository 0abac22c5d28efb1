"""What an experiment leaves in its folder, written as it is produced (a killed run keeps its steps).

    <out>/config.yaml            the composed configuration
    <out>/targets/<n>_<posture>.png   each target image (and its label map on the sim)
    <out>/steps.csv              every step of every run, one line per step, flushed as it happens
    <out>/runs/<run>/            steps.csv, overlay_first.png, overlay_final.png, summary.json
    <out>/curves/<series>_n<N>.csv    mean ± std normalized MSE per step (rewritten after every run)
    <out>/figures/nmse.png       the curves, plotted at the end
    <out>/metrics.json           results[series][N] (written first, rewritten after every run)

The folder is the run's own: a run takes a folder that is absent or empty, or one a run wrote before, which
its metrics.json (written before anything else) shows; DVC's .gitignore may sit beside. Any other folder is
refused before anything in it changes, and a run only ever replaces the names above, inside its folder.
"""

from __future__ import annotations

import csv
import io
import os
import re
import shutil
from pathlib import Path

import numpy as np
import yaml

from src.data.atomic import LoadError, read_json, write_json, write_png, write_text
from src.experiments.metrics import robot_silhouette
from src.rig.base import Frame

STEP_FIELDS = ["run", "series", "variant", "condition", "n_modules", "posture", "trial", "step", "skipped",
               "n_detected", "mse", "nmse", "noise_floor_mse", "backbone_error_mm", "tip_error_mm",
               "tip_error_plane_mm", "tip_error_depth_mm", "iou_mean", "iou_modules", "channels_found",
               "channels_filled", "discrepancy", "taken_back", "volts", "v_hat", "perception_ms",
               "reconstruct_ms", "predict_ms", "compute_ms", "rig_ms"]
# metrics.json last: a reset cut short still leaves the folder known as a run's
OWNED = ("config.yaml", "targets", "steps.csv", "runs", "curves", "figures", "metrics.json")
BESIDE = (".gitignore",)  # DVC lists an evaluate stage's outs there: neither a run's nor removed by one
LEFTOVER = re.compile(r"\.(?:" + "|".join(re.escape(n) for n in OWNED) + r")\..+\.tmp")  # a killed atomic write

TARGET_RGB = np.array([220, 40, 40], np.float32)
ACTUAL_RGB = np.array([40, 70, 220], np.float32)


def safe_name(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", text).strip("-")


def overlay_image(target: Frame, current: Frame) -> np.ndarray:
    """The target silhouette in red, the current one in blue (overlap purple), on white."""
    t = robot_silhouette(target.image, target.labels)
    c = robot_silhouette(current.image, current.labels)
    if t.shape != c.shape:
        raise ValueError(f"overlay: target is {t.shape}, current image is {c.shape}")
    out = np.full(t.shape + (3,), 255.0, np.float32)
    out[t & ~c] = TARGET_RGB
    out[c & ~t] = ACTUAL_RGB
    out[t & c] = (TARGET_RGB + ACTUAL_RGB) / 2
    return out.astype(np.uint8)


class OutputFolderError(ValueError):
    """out_dir is not a folder this runner may write into (it holds what no run wrote)."""


class CsvAppender:
    """A CSV file that gets one complete, flushed and synced line per row (SIGKILL loses at most one)."""

    def __init__(self, path: Path, fields: list[str]) -> None:
        self.path, self.fields = path, fields
        path.parent.mkdir(parents=True, exist_ok=True)
        if not path.exists():
            self._write(",".join(fields) + "\n")

    def _write(self, text: str) -> None:
        with self.path.open("a", newline="") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())

    def append(self, row: dict) -> None:
        buf = io.StringIO()
        csv.DictWriter(buf, self.fields, extrasaction="ignore", lineterminator="\n").writerow(row)
        self._write(buf.getvalue())


class ExperimentOutputs:
    def __init__(self, out_dir: str | Path) -> None:
        self.root = Path(out_dir)
        self.steps = None

    def check_own(self) -> None:
        """Refuse (`OutputFolderError`, one line) a folder that is not this runner's to replace; changes nothing."""
        root = self.root
        if not root.exists():
            return
        if not root.is_dir():
            raise OutputFolderError(f"out_dir {root}: is a file, not a folder")
        names = sorted(p.name for p in root.iterdir() if p.name not in BESIDE and not LEFTOVER.fullmatch(p.name))
        foreign = [n for n in names if n not in OWNED]
        if foreign:
            shown = ", ".join(foreign[:5]) + (f" and {len(foreign) - 5} more" if len(foreign) > 5 else "")
            raise OutputFolderError(f"out_dir {root} holds {shown}, which no experiment run wrote: a run writes only "
                                    f"into a fresh or empty folder, or one a run wrote before; give another out_dir")
        if names and not self.written_by_a_run():
            raise OutputFolderError(f"out_dir {root} holds {', '.join(names)} but no metrics.json of an experiment "
                                    f"run, so nothing shows a run wrote them: give another out_dir")

    def written_by_a_run(self) -> bool:
        """Whether the folder's metrics.json is one an experiment run wrote."""
        path = self.root / "metrics.json"
        if not path.is_file():
            return False
        try:
            metrics = read_json(path, "experiment metrics")
        except LoadError:
            return False
        return isinstance(metrics, dict) and isinstance(metrics.get("experiment"), str) and "runs_planned" in metrics

    def reset(self, metrics: dict) -> None:
        """Take the folder (`check_own`) and replace a previous run's outputs with `metrics` (the experiment's
        metrics.json before its first run), written first. Only the names it owns go, and only inside the folder."""
        self.check_own()
        self.root.mkdir(parents=True, exist_ok=True)
        leftovers = [p for p in self.root.iterdir() if LEFTOVER.fullmatch(p.name)]
        for path in [self.root / name for name in OWNED] + leftovers:
            if path.is_symlink() or path.is_file():
                path.unlink()  # a link goes, never what it points to
            elif path.is_dir():
                shutil.rmtree(path)
        self.write_metrics(metrics)
        self.steps = CsvAppender(self.root / "steps.csv", STEP_FIELDS)

    def write_config(self, cfg: dict) -> None:
        write_text(self.root / "config.yaml", yaml.safe_dump(cfg, sort_keys=False))

    def write_target(self, n_modules: int, posture: str, frame: Frame) -> Path:
        path = self.root / "targets" / f"n{n_modules}_{safe_name(posture)}.png"
        write_png(path, frame.image)
        if frame.labels is not None:
            write_png(path.with_name(path.stem + "_labels.png"), frame.labels)
        return path

    def run_dir(self, run_id: str) -> Path:
        return self.root / "runs" / run_id

    def run_steps(self, run_id: str) -> CsvAppender:
        return CsvAppender(self.run_dir(run_id) / "steps.csv", STEP_FIELDS)

    def write_overlay(self, run_id: str, which: str, target: Frame, current: Frame) -> Path:
        path = self.run_dir(run_id) / f"overlay_{which}.png"
        write_png(path, overlay_image(target, current))
        return path

    def write_run_summary(self, run_id: str, summary: dict) -> Path:
        path = self.run_dir(run_id) / "summary.json"
        write_json(path, summary)
        return path

    def read_run_summary(self, run_id: str) -> dict | None:
        path = self.run_dir(run_id) / "summary.json"
        return read_json(path, f"summary of run {run_id}") if path.is_file() else None

    def write_curves(self, curves: dict[tuple[str, int], dict]) -> list[Path]:
        paths = []
        for (series, n), c in curves.items():
            path = self.root / "curves" / f"{safe_name(series)}_n{n}.csv"
            lines = ["step,nmse_mean,nmse_std,runs"]
            lines += [f"{t},{m:.6f},{s:.6f},{c['runs']}" for t, (m, s) in enumerate(zip(c["mean"], c["std"],
                                                                                       strict=True))]
            write_text(path, "\n".join(lines) + "\n")
            paths.append(path)
        return paths

    def write_metrics(self, metrics: dict) -> Path:
        path = self.root / "metrics.json"
        write_json(path, metrics)
        return path
