"""Data capture: the single-module voltage grid and random whole-body poses, resumable.

Layout under the output directory:

    grid/  grid_00000.png ...        single-module images over the voltage grid
           labels/grid_00000.png     ground-truth label maps (sim only, see src.core.labels)
           manifest.jsonl            one line per finished sample
    poses/ pose_n3_012.png + .json   whole-body images with LabelMe annotations beside them
           labels/...  manifest.jsonl

A sample's files are written atomically and its manifest line is appended last, so a killed run
leaves only whole samples; a rerun skips every sample whose manifest line matches the plan (same
id, voltages, module count, seed and rig configuration) and ends with exactly the planned set.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import logging
import os
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from src.core.workers import ordered_map, worker_count
from src.data import atomic
from src.data.labelme import labelme_document, shapes_from_labels
from src.rig import make_rig
from src.rig.base import Frame, Rig

log = logging.getLogger(__name__)
MANIFEST = "manifest.jsonl"


@dataclass(frozen=True)
class Sample:
    id: str
    n_modules: int
    volts: tuple[tuple[float, float, float], ...]  # one (L, C, R) triple per module
    seed: int  # sensor-noise seed of this capture
    # The one module whose voltages the grid varies, when the others are passive neighbours
    # (capture_context); None: every module is as planned (the grid's single module, the poses).
    driven: int | None = None

    @property
    def file(self) -> str:
        return f"{self.id}.png"


def grid_plan(step_v: float, v_max: float, seed: int) -> list[Sample]:
    """Every (L, C, R) in {0, step, ..., v_max}^3 on one module: 11^3 = 1331 at 0.5 V."""
    levels = np.round(np.arange(0.0, v_max + 1e-9, step_v), 6)
    return [
        Sample(f"grid_{i:05d}", 1, ((float(a), float(b), float(c)),), seed * 1_000_003 + i)
        for i, (a, b, c) in enumerate(itertools.product(levels, repeat=3))
    ]


def pose_plan(per_n: int, module_counts: Iterable[int], v_max: float, seed: int,
              coherence: tuple[float, float] = (0.0, 1.0)) -> list[Sample]:
    """`per_n` random voltage patterns for each module count, seeded per (seed, N).

    Each pose mixes one pattern shared by all modules with one per module, v_m = a·shared + (1 − a)·own,
    a drawn from `coherence`: a = 0 gives independent modules (bends that mostly cancel along the
    chain), a = 1 the whole robot bending one way, as in the experiments' target postures.
    """
    plan = []
    lo, hi = coherence
    for n in module_counts:
        rng = np.random.default_rng([seed, n])
        for i in range(per_n):
            a = rng.uniform(lo, hi)
            shared, own = rng.uniform(0.0, v_max, size=(1, 3)), rng.uniform(0.0, v_max, size=(n, 3))
            v = np.round(a * shared + (1 - a) * own, 3)
            plan.append(Sample(f"pose_n{n}_{i:03d}", n, tuple(map(tuple, v.tolist())),
                               seed * 1_000_003 + 100_000 * n + i))
    return plan


# A hard chain bends the whole robot one way, hard: these muscle groups driven high, the others low. The first two
# bend in depth (toward and away from the front camera), where tip modules foreshorten; the rest in the image plane.
HARD_BENDS = ((1,), (0, 2), (0,), (2,), (0, 1), (1, 2))
HARD_BEND_WEIGHTS = (0.3, 0.3, 0.1, 0.1, 0.1, 0.1)


def hard_pose_plan(per_n: int, module_counts: Iterable[int], v_max: float, seed: int,
                   drive: tuple[float, float] = (0.8, 1.0), share: tuple[float, float] = (0.9, 1.0),
                   name: str = "hard") -> list[Sample]:
    """`per_n` strongly bent chains per module count, seeded per (seed, N): a bend common to all modules (one
    of `HARD_BENDS`, its muscles at `drive` (80-100 %) of V_max, the others at 0-5 %) mixed `share` (90-100 %)
    with one per module, so the bends add up down the chain and the tip turns furthest. Ids `<name>_n<N>_<i>`."""
    plan = []
    for n in module_counts:
        rng = np.random.default_rng([seed, n, 1])
        for i in range(per_n):
            bend = HARD_BENDS[rng.choice(len(HARD_BENDS), p=HARD_BEND_WEIGHTS)]
            shared = rng.uniform(0.0, 0.05 * v_max, size=(1, 3))
            shared[0, list(bend)] = rng.uniform(drive[0] * v_max, drive[1] * v_max, size=len(bend))
            a = rng.uniform(*share)
            v = np.round(a * shared + (1 - a) * rng.uniform(0.0, v_max, size=(n, 3)), 3)
            plan.append(Sample(f"{name}_n{n}_{i:03d}", n, tuple(map(tuple, v.tolist())),
                               seed * 1_000_003 + 100_000 * n + 50_000 + i))
    return plan


def training_pose_plan(capture: dict, v_max: float) -> list[Sample]:
    """The whole-body poses the module segmenters train on (params.yaml `capture`): `poses_per_n` random poses and
    `bent_per_n` chains bent one way, from 50 % to all of V_max, so tips turned far in depth are among them."""
    random = pose_plan(int(capture["poses_per_n"]), capture["module_counts"], v_max, int(capture["seed"]),
                       tuple(capture["pose_coherence"]))
    bent = hard_pose_plan(int(capture["bent_per_n"]), capture["module_counts"], v_max, int(capture["bent_seed"]),
                          drive=(0.5, 1.0), share=(0.7, 1.0), name="bent")
    return random + bent


def config_hash(rig_cfg: dict) -> str:
    """Identifies the rig configuration a sample was captured with."""
    return hashlib.sha256(json.dumps(rig_cfg, sort_keys=True).encode()).hexdigest()[:16]


def read_manifest(directory: str | Path) -> list[dict]:
    """Manifest records; a torn last line (killed mid-append) is ignored."""
    path = Path(directory) / MANIFEST
    if not path.exists():
        return []
    records = []
    for line in path.read_text().splitlines():
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            log.warning("%s: ignoring a torn manifest line", path)
    return records


def _record(sample: Sample, rig_hash: str) -> dict:
    rec = {**asdict(sample), "volts": [list(v) for v in sample.volts], "file": sample.file, "rig": rig_hash}
    if rec["driven"] is None:  # absent, so the manifests written before the field existed still resume
        del rec["driven"]
    return rec


def pair_module(record: dict) -> int:
    """The module of a grid record that a (mask, voltage) pair is made of: the driven one (0 on a single module)."""
    return int(record.get("driven") or 0)


def capture_set(
    plan: list[Sample],
    directory: str | Path,
    rig_for: Callable[[int], Rig],
    rig_hash: str,
    annotate: bool = False,
    desc: str = "capture",
    workers: int | None = None,
) -> dict:
    """Capture every planned sample not already done; returns counts {planned, captured, reused}.

    `rig_for(n)` gives an open rig of n modules (the caller owns it and vents it). `annotate`
    writes LabelMe JSON beside each image from the sim's ground truth. A simulated `OneRobotAtATime` renders
    in `workers` processes (default: `worker_count()`, one per core), each with robots of its own: a sample
    is a pure function of its voltages and seed, and the manifest is still written in plan order.
    """
    directory = Path(directory)
    (directory / "labels").mkdir(parents=True, exist_ok=True)
    planned = {s.id: _record(s, rig_hash) for s in plan}
    done = {}
    for rec in read_manifest(directory):
        if planned.get(rec.get("id")) == rec and (directory / rec["file"]).exists():
            done[rec["id"]] = rec
    todo = [s for s in plan if s.id not in done]
    if done:
        log.info("%s: resuming, %d of %d samples already captured", directory, len(done), len(plan))
    # Rewrite the manifest with only the valid records before appending to it.
    atomic.write_text(directory / MANIFEST, "".join(json.dumps(done[s.id]) + "\n" for s in plan if s.id in done))
    simulated = isinstance(rig_for, OneRobotAtATime) and rig_for.cfg["kind"] == "sim"
    if not simulated:
        workers = 1  # one robot on the frame, one serial port
    elif workers is None:
        workers = worker_count(len(todo) // MIN_SAMPLES_PER_WORKER)
    with open(directory / MANIFEST, "a") as manifest:
        captured = ordered_map(_capture_one, todo, workers, _capture_state, rig_for, directory, annotate)
        for sample_id in tqdm(captured, desc=desc, unit="img", total=len(todo), disable=not todo):
            manifest.write(json.dumps(planned[sample_id]) + "\n")
            manifest.flush()
            os.fsync(manifest.fileno())
    _remove_unplanned(directory, set(planned))
    return {"planned": len(plan), "captured": len(todo), "reused": len(done)}


MIN_SAMPLES_PER_WORKER = 20  # below this a worker process costs more to start than it saves


def _capture_state(rig_for: Callable[[int], Rig], directory: Path, annotate: bool) -> tuple:
    return rig_for, directory, annotate


def _capture_one(state: tuple, sample: Sample) -> str:
    """Capture one sample and write its files (not its manifest line); returns its id."""
    rig_for, directory, annotate = state
    rig = rig_for(sample.n_modules)
    rig.reseed(sample.seed)
    frame = rig.step(np.asarray(sample.volts))
    atomic.write_png(directory / sample.file, frame.image)
    if frame.labels is not None:
        atomic.write_png(directory / "labels" / sample.file, frame.labels)
        if annotate:
            h, w = frame.labels.shape
            doc = labelme_document(sample.file, h, w, shapes_from_labels(frame.labels))
            atomic.write_json(directory / f"{sample.id}.json", doc)
    return sample.id


def _remove_unplanned(directory: Path, ids: set[str]) -> None:
    """Drop files of samples that a changed plan no longer contains, and stale temporaries."""
    for path in list(directory.glob("*")) + list((directory / "labels").glob("*")):
        if path.is_file() and path.name != MANIFEST and (path.name.startswith(".") or path.stem not in ids):
            path.unlink()


def capture_sources(dirs: list[Path]) -> list[tuple[Path, str]]:
    """(capture directory, id prefix) for each of `dirs`: a directory with a manifest, or one whose
    subdirectories have them (capture_tilted's one per base pitch; their ids get the subdirectory's name)."""
    sources = []
    for grid in dirs:
        if (grid / MANIFEST).exists():
            sources.append((grid, ""))
            continue
        subdirs = sorted(d for d in grid.glob("*") if (d / MANIFEST).exists())
        if not subdirs:
            raise FileNotFoundError(f"{grid}: no grid captures ({MANIFEST} missing here and in its subdirectories)")
        sources += [(d, f"{d.name}/") for d in subdirs]
    return sources


class OneRobotAtATime:
    """`rig_for(n)` for `capture_set`: one open rig at a time, closed (vented) before a rig of another module
    count is opened. On the hardware rig it first asks, with `prompt` (`{n}`: the module count; None: no
    question), for that robot to be mounted: there is one frame and one serial port. `view` names an extra
    camera whose image the captures store (`ViewOf`). Use it as a context manager; a copy sent to a worker
    process opens robots of its own."""

    def __init__(self, rig_cfg: dict, prompt: str | None = "Mount a {n}-module robot on the frame, then press Enter ",
                 view: str | None = None) -> None:
        self.cfg, self.prompt, self.view = rig_cfg, prompt, view
        self._rig: Rig | None = None

    def __call__(self, n: int) -> Rig:
        if self._rig is None or self._rig.n_modules != n:
            self.close()
            if self.cfg["kind"] == "hardware" and self.prompt is not None:
                input(self.prompt.format(n=n))
            self._rig = make_rig(self.cfg, n).__enter__()  # SIGTERM raises, so close() still vents
        return self._rig if self.view is None else ViewOf(self._rig, self.view)

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_rig": None}  # an open rig stays in the process that opened it

    def close(self) -> None:
        if self._rig is not None:
            rig, self._rig = self._rig, None
            rig.__exit__(None, None, None)  # vents the rig

    def __enter__(self) -> OneRobotAtATime:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class ViewOf:
    """A rig whose captures are one of its extra views (what `capture_set` stores is `frame.image`)."""

    def __init__(self, rig: Rig, view: str) -> None:
        self.rig, self.view = rig, view

    def reseed(self, seed: int | list[int]) -> None:
        self.rig.reseed(seed)

    def step(self, volts: np.ndarray) -> Frame:
        f = self.rig.step(volts)
        if self.view not in f.views:
            raise ValueError(f"the rig renders no {self.view!r} view (views: {sorted(f.views)}); enable it in the "
                             "stage's rig overrides, e.g. camera.side_view=true")
        return Frame(image=f.views[self.view], volts=f.volts, labels=f.view_labels.get(self.view),
                     backbone_mm=f.backbone_mm)
