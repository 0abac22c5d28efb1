"""Bad input on the smoke/oracle profile (one N, one posture, 2 steps, no MLflow): a run must never lose results
it did not write, take an empty value for "not given", report a write that did not happen, fail to say which
file did not load, or stop without saying that the rig was vented and leaving metrics.json behind."""

from __future__ import annotations

import json
import logging
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from src.config import ROOT
from src.data.atomic import LoadError, write_image
from src.experiments.outputs import OWNED, ExperimentOutputs, OutputFolderError
from src.experiments.runner import ExperimentError, run_experiment
from src.experiments.stops import run_cli
from src.learning.models import build_predictor, save_checkpoint
from src.rig import sim
from tests.test_experiments_support import (
    EXPERIMENTS,
    RecordingSim,
    controller_meta,
    experiment_config,
    tiny_overrides,
)

pytest_plugins = ["tests.test_experiments_support"]  # tiny_models

RUN = "paper_n1_rightward_t0"


def tiny(models: Path, out: Path, *extra: str) -> dict:
    """structural, paper only, N = 1, rightward, 2 steps, oracle perception."""
    return experiment_config("structural", models, out, "only_variants=[paper]", *extra)


def snapshot(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def recording(rigs: list, cls: type = RecordingSim) -> Callable[[dict, int], RecordingSim]:
    """A rig factory that keeps every rig it makes in `rigs`."""
    def factory(cfg: dict, n: int) -> RecordingSim:
        rigs.append(cls(cfg, n))
        return rigs[-1]
    return factory


def vented_and_closed(rig: RecordingSim) -> bool:
    return not rig.sent[-1].any() and rig._renderer is None


def cli(*overrides: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "src.run_experiment", *overrides], cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout, env={**os.environ, "PYTHONPATH": str(ROOT), "MUJOCO_GL": "egl"})


def cli_overrides(models: Path, out: Path, *extra: str) -> list[str]:
    return tiny_overrides("structural", models, out, "only_variants=[paper]", *extra)


# --- 1. the output folder is the run's own ---------------------------------------------------------------------
def reports_like(folder: Path) -> Path:
    """A folder like reports/: the summary's 16 figures, beside other results."""
    (folder / "figures").mkdir(parents=True)
    for i in range(16):
        (folder / "figures" / f"figure_{i}.png").write_bytes(b"\x89PNG figure %d" % i)
    (folder / "summary.md").write_text("# Summary\n")
    (folder / "learning").mkdir()
    (folder / "learning" / "metrics.json").write_text('{"val_mae_volts": 0.1}\n')
    return folder


def test_a_folder_holding_other_results_is_refused_untouched(tiny_models, tmp_path):
    reports = reports_like(tmp_path / "reports")
    before = snapshot(reports)
    with pytest.raises(OutputFolderError, match=re.escape(f"out_dir {reports} holds learning, summary.md")):
        run_experiment(tiny(tiny_models, reports, "target.voltages=[[4,0,1]]"))
    assert snapshot(reports) == before


@pytest.mark.parametrize("kind", ["owned_names_only", "foreign_metrics", "a_file"])
def test_a_folder_no_run_wrote_is_refused_even_with_a_runs_names(tiny_models, tmp_path, kind):
    out = tmp_path / "out"
    if kind == "a_file":
        out.write_text("not a folder\n")
        match = "is a file"
    else:
        (out / "figures").mkdir(parents=True)
        (out / "figures" / "keep.png").write_bytes(b"figure")
        if kind == "foreign_metrics":
            (out / "metrics.json").write_text('{"accuracy": 0.9}\n')
        match = "no metrics.json of an experiment run"
    before = out.read_bytes() if kind == "a_file" else snapshot(out)
    with pytest.raises(OutputFolderError, match=match):
        run_experiment(tiny(tiny_models, out))
    assert (out.read_bytes() if kind == "a_file" else snapshot(out)) == before


def test_a_runs_own_folder_is_reused_and_nothing_else_there_is_touched(tiny_models, tmp_path):
    out = tmp_path / "exp"
    out.mkdir()
    gitignore = "/runs\n/targets\n/figures\n/steps.csv\n/config.yaml\n"
    (out / ".gitignore").write_text(gitignore)  # an evaluate stage's folder once DVC has removed its outs
    run_experiment(tiny(tiny_models, out))
    (out / "runs" / "stale_run").mkdir()
    (out / ".metrics.json.abc123.tmp").write_text("{")  # a write cut short by SIGKILL
    m = run_experiment(tiny(tiny_models, out))  # its own metrics.json marks the folder as a run's
    assert m["runs_finished"] == 1 and not (out / "runs" / "stale_run").exists()
    assert not (out / ".metrics.json.abc123.tmp").exists() and (out / ".gitignore").read_text() == gitignore
    (out / "notes.txt").write_text("the lab's own notes\n")
    before = snapshot(out)
    with pytest.raises(OutputFolderError, match="holds notes.txt"):
        run_experiment(tiny(tiny_models, out))
    assert snapshot(out) == before


@pytest.mark.parametrize("exp", EXPERIMENTS)
def test_the_evaluate_stages_folders_are_the_experiments_own(tmp_path, exp):
    committed = ROOT / "reports" / "experiments" / exp
    ExperimentOutputs(committed).check_own()  # as committed: metrics.json, curves/, DVC's outs
    removed = tmp_path / exp  # as `dvc repro` leaves it before the stage runs: DVC has removed every out
    removed.mkdir()
    shutil.copy(committed / ".gitignore", removed / ".gitignore")
    ExperimentOutputs(removed).check_own()
    assert {line.strip("/") for line in (committed / ".gitignore").read_text().split()} <= set(OWNED)


# --- 2. an empty value is not "not given" ----------------------------------------------------------------------
@pytest.mark.parametrize(("override", "key"), [
    ("target.voltages=[]", "target.voltages"),
    ("target.image=''", "target.image"),
    ("target.labels=''", "target.labels"),
    ("target.labels=labels.png", "target.labels"),  # a label map without its image
    ("only_variants=[]", "only_variants"),
    ("exp.module_counts=[]", "module_counts"),
    ("exp.postures=[]", "postures"),
    ("exp.title=''", "title"),
    ("+exp.conditions.nominal.scene={}", "conditions.nominal.scene"),  # would run as nominal
    ("out_dir=''", "out_dir"),
    ("models_dir=''", "models_dir"),
    ("perception=''", "perception"),
])
def test_an_empty_value_is_refused_naming_its_key(tiny_models, tmp_path, override, key):
    out = tmp_path / "out"
    with pytest.raises(ValueError, match=re.escape(key)):
        run_experiment(tiny(tiny_models, out, override))
    assert not out.exists()
    assert not (tmp_path / "reports").exists()


@pytest.mark.parametrize("case", ["folder", "voltages", "image"])
def test_the_command_refuses_in_one_line_and_runs_nothing(tiny_models, tmp_path, case):
    reports = reports_like(tmp_path / "reports")
    out = reports if case == "folder" else tmp_path / "out"
    extra = {"folder": "target.voltages=[[4,0,1]]", "voltages": "target.voltages=[]", "image": "target.image=''"}
    before = snapshot(reports)
    proc = cli(*cli_overrides(tiny_models, out, extra[case]))
    text = proc.stdout + proc.stderr
    assert proc.returncode == 2, text
    key = {"folder": f"out_dir {reports}", "voltages": "target.voltages:", "image": "target.image:"}[case]
    assert len([line for line in text.splitlines() if key in line]) == 1 and "Traceback" not in text, text
    assert "runs (" not in text  # the experiment never started
    assert snapshot(reports) == before and (case == "folder" or not out.exists())


# --- 3. every write is checked ---------------------------------------------------------------------------------
@pytest.mark.parametrize("where", ["missing_folder", "folder_is_a_file", "no_suffix"])
def test_the_sim_render_command_fails_when_nothing_is_written(tmp_path, capsys, where):
    (tmp_path / "a_file").write_text("x")
    out = {"missing_folder": tmp_path / "no" / "such" / "x.png", "folder_is_a_file": tmp_path / "a_file" / "x.png",
           "no_suffix": tmp_path / "overview"}[where]
    assert sim.main(["render", str(out), "--modules", "1"]) == 2
    err = capsys.readouterr().err
    assert str(out) in err and err.count("\n") == 1, err
    assert not out.exists() and not (tmp_path / "no").exists()


def test_the_sim_render_command_writes_what_imwrite_wrote(tmp_path, capsys):
    out = tmp_path / "pose.png"
    assert sim.main(["render", str(out), "--modules", "1"]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    assert cv2.imread(str(out)) is not None
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (24, 32, 3), np.uint8)
    for suffix in (".png", ".jpg"):
        cv2.imwrite(str(tmp_path / f"imwrite{suffix}"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        write_image(tmp_path / f"checked{suffix}", rgb)
        assert (tmp_path / f"imwrite{suffix}").read_bytes() == (tmp_path / f"checked{suffix}").read_bytes()


def test_a_failed_write_stops_the_experiment_naming_the_file(tiny_models, tmp_path, monkeypatch, caplog):
    rigs: list = []
    monkeypatch.setattr(cv2, "imencode", lambda *a, **k: (False, None))  # as a full disk or a codec would fail
    out = tmp_path / "out"
    with caplog.at_level(logging.INFO):
        status = run_cli(run_experiment, tiny(tiny_models, out), rig_factory=recording(rigs))
    assert status == 2
    target_png = out / "targets" / "n1_rightward.png"
    assert any(str(target_png) in r.getMessage() and r.levelno == logging.ERROR for r in caplog.records)
    assert vented_and_closed(rigs[0]) and not target_png.exists()
    m = json.loads((out / "metrics.json").read_text())
    assert m["interrupted"]["error"].startswith("WriteError") and str(target_png) in m["interrupted"]["error"]


def test_no_unchecked_image_writes_in_src():
    found = {p.relative_to(ROOT).as_posix() for p in (ROOT / "src").rglob("*.py") if "cv2.imwrite(" in p.read_text()}
    assert not found, f"cv2.imwrite returns False instead of raising; use src.data.atomic: {found}"


def test_no_torch_load_outside_the_checked_loader():
    """Every checkpoint load goes through `load_torch`, which names the file and keeps weights_only=True."""
    found = {p.relative_to(ROOT).as_posix() for p in (ROOT / "src").rglob("*.py")
             if "torch.load(" in p.read_text()} - {"src/data/atomic.py"}
    assert not found, f"torch.load outside src.data.atomic.load_torch: {found}"


@pytest.mark.parametrize("content", [b"", b"PK\x03\x04 truncated", b"not a zip at all"])
def test_a_broken_mask_set_names_its_file(tmp_path, content):
    from src.learning.maskset import load_maskset

    path = tmp_path / "base.npz"
    path.write_bytes(content)
    with pytest.raises(LoadError, match=r"base\.npz: not a mask set") as e:
        load_maskset(path)
    assert "\n" not in str(e.value)


def test_a_broken_resume_state_names_its_file(tmp_path):
    from src.core.training import load_resume

    path = tmp_path / "controller_paper.resume.pt"
    path.write_bytes(b"PK\x03\x04 truncated")
    model = torch.nn.Linear(2, 2)
    with pytest.raises(LoadError, match=r"controller_paper\.resume\.pt: paper's resume state \(delete it"):
        load_resume(path, "fp", model, torch.optim.Adam(model.parameters()), "paper")


# --- 4. every load names the file and the variant --------------------------------------------------------------
def corrupt(path: Path, how: str) -> None:
    data = path.read_bytes()
    if how == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif how == "empty":
        path.write_bytes(b"")
    elif how == "list":
        torch.save([1, 2, 3], path)
    elif how == "nan_weights":
        ckpt = torch.load(path, weights_only=True)
        ckpt["state_dict"] = {k: torch.full_like(v, float("nan")) if v.is_floating_point() else v
                              for k, v in ckpt["state_dict"].items()}
        torch.save(ckpt, path)
    elif how == "other_kind":
        ckpt = torch.load(path, weights_only=True)
        ckpt["meta"]["kind"] = "reconstructor"
        torch.save(ckpt, path)
    elif how == "other_network":
        meta = {**controller_meta("paper"), "arch": {"channels": [4, 4, 4], "kernel": 3, "hidden": 8, "dropout": 0}}
        ckpt = torch.load(path, weights_only=True)
        ckpt["state_dict"] = build_predictor(meta).state_dict()
        torch.save(ckpt, path)


@pytest.fixture
def models_copy(tiny_models, tmp_path) -> Path:
    models = tmp_path / "models"
    shutil.copytree(tiny_models, models)
    return models


@pytest.mark.parametrize(("how", "says"), [
    ("truncated", "controller checkpoint is truncated or not a checkpoint"),
    ("empty", "controller checkpoint is truncated or not a checkpoint"),
    ("list", "controller checkpoint holds a list"),
    ("nan_weights", "non-finite weights"),
    ("other_kind", "not a controller checkpoint"),
    ("other_network", "does not fit its network"),
])
def test_a_bad_controller_checkpoint_is_named_with_its_variant(models_copy, tmp_path, how, says):
    corrupt(models_copy / "controller_paper.pt", how)
    out = tmp_path / "out"
    with pytest.raises(LoadError) as info:
        run_experiment(tiny(models_copy, out))
    message = str(info.value)
    assert message.startswith(f"controller 'paper': {models_copy / 'controller_paper.pt'}: ") and says in message
    assert "\n" not in message and not out.exists()


@pytest.mark.parametrize(("name", "perception"), [("reconstructor.pt", "oracle"),
                                                  ("module_segmenter.pt", "learned")])
def test_a_bad_reconstructor_or_segmenter_is_named(models_copy, tmp_path, name, perception):
    corrupt(models_copy / name, "truncated")
    with pytest.raises(LoadError, match=re.escape(f"{models_copy / name}: ")) as info:
        run_experiment(tiny(models_copy, tmp_path / "out", f"perception={perception}"))
    assert "truncated or not a checkpoint" in str(info.value) and "controller 'paper'" in str(info.value)


def test_a_target_image_that_is_not_an_image_is_named(tiny_models, tmp_path):
    bad = tmp_path / "target.png"
    bad.write_text("not an image")
    with pytest.raises(OSError, match=re.escape(f"{bad}: missing or not a readable image")):
        run_experiment(tiny(tiny_models, tmp_path / "out", f"target.image={bad}"))
    assert not (tmp_path / "out").exists()


def test_non_finite_predictions_stop_the_run_vented_with_the_reason(models_copy, tmp_path):
    meta = controller_meta("paper")
    model = build_predictor(meta)
    with torch.no_grad():  # finite weights whose reading overflows float32: v_hat = 1e38 x V_max = inf
        model.head[-1].weight.zero_()
        model.head[-1].bias.fill_(1e38)
    save_checkpoint(models_copy / "controller_paper.pt", model, meta)
    rigs: list = []
    out = tmp_path / "out"
    with pytest.raises(ExperimentError, match="non-finite"):
        run_experiment(tiny(models_copy, out), rig_factory=recording(rigs), raise_on_failure=True)
    m = json.loads((out / "metrics.json").read_text())
    assert m["runs_finished"] == 0 and [f["run"] for f in m["failed_runs"]] == [RUN]
    assert "step 1: controller 'paper' estimated non-finite voltages" in m["failed_runs"][0]["error"]
    assert vented_and_closed(rigs[0])
    summary = json.loads((out / "runs" / RUN / "summary.json").read_text())
    assert summary["status"] == "failed" and summary["steps_done"] == 1


# --- 5. a stop says where, vents, and leaves metrics.json ------------------------------------------------------
class StopAt(RecordingSim):
    """Raises `error` at the `at`-th settle (1: the target capture; 2, 3, ...: the run's steps 0, 1, ...)."""

    at, error, settles = 1, KeyboardInterrupt, 0

    def settle(self):
        type(self).settles += 1
        if type(self).settles == self.at:
            raise self.error("stop")
        super().settle()


@pytest.mark.parametrize(("at", "error", "line"), [
    (1, KeyboardInterrupt, "interrupted while capturing target n1_rightward: rig vented, results so far in {out}/"),
    (5, KeyboardInterrupt, f"interrupted at step 3 of run {RUN} [1/1]: rig vented, results so far in {{out}}/"),
    (5, SystemExit, f"interrupted at step 3 of run {RUN} [1/1]: rig vented, results so far in {{out}}/"),
    (5, RuntimeError, f"stopped at step 3 of run {RUN} [1/1] (RuntimeError: stop): rig vented, results so far in "
                      "{out}/"),
])
def test_a_stop_says_where_vents_and_leaves_metrics(tiny_models, tmp_path, caplog, at, error, line):
    stop = type("Stop", (StopAt,), {"at": at, "error": error, "settles": 0})
    rigs: list = []
    out = tmp_path / "out"
    with caplog.at_level(logging.INFO), pytest.raises(error):
        run_experiment(tiny(tiny_models, out, "steps=6"), rig_factory=recording(rigs, stop))
    assert vented_and_closed(rigs[0]) and any(v.any() for v in rigs[0].sent)  # pressurised before, vented after
    assert [r.getMessage() for r in caplog.records if "rig vented" in r.getMessage()] == [line.format(out=out)]
    m = json.loads((out / "metrics.json").read_text())
    assert m["interrupted"]["error"].startswith(error.__name__) and m["runs_finished"] == 0
    if at == 1:
        assert m["interrupted"]["during"] == "capturing target n1_rightward" and m["failed_runs"] == []
    else:
        assert m["interrupted"]["run"] == RUN and m["interrupted"]["step"] == 3
        assert [f["run"] for f in m["failed_runs"]] == [RUN]


def test_a_stop_while_mlflow_opens_its_run_is_recorded(tiny_models, tmp_path, monkeypatch, caplog):
    """MLflow's first open of a store takes seconds (its schema): a Ctrl-C then is recorded like any other."""
    import contextlib

    from src.experiments import runner

    @contextlib.contextmanager
    def slow_store(*args, **kwargs):
        raise KeyboardInterrupt
        yield

    monkeypatch.setattr(runner, "tracking_run", slow_store)
    out = tmp_path / "out"
    with caplog.at_level(logging.INFO), pytest.raises(KeyboardInterrupt):
        run_experiment(tiny(tiny_models, out))
    assert [r.getMessage() for r in caplog.records if "rig vented" in r.getMessage()] == [
        f"interrupted while opening the MLflow run: rig vented, results so far in {out}/"]
    m = json.loads((out / "metrics.json").read_text())
    assert m["interrupted"]["during"] == "opening the MLflow run" and m["runs_finished"] == 0


@pytest.mark.parametrize(("signum", "status"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_the_command_says_where_it_stopped_in_one_line(tiny_models, tmp_path, signum, status):
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "src.run_experiment",
           *cli_overrides(tiny_models, out, "steps=40", "exp.variants.paper.reconstruct=false")]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT), "MUJOCO_GL": "egl"})
    steps = out / "runs" / RUN / "steps.csv"
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if steps.is_file() and len(steps.read_text().splitlines()) >= 3:  # header, steps 0 and 1
                break
            time.sleep(0.1)
        assert proc.poll() is None, proc.communicate()[0][-2000:]
        proc.send_signal(signum)
        text = proc.communicate(timeout=60)[0]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    assert proc.returncode == status, text
    lines = [line for line in text.splitlines() if "rig vented" in line]
    assert len(lines) == 1 and "Traceback" not in text, text
    where = re.escape(f"{out}/")
    assert re.search(rf"interrupted at step \d+ of run {RUN} \[1/1\]: rig vented, results so far in {where}", lines[0])
    m = json.loads((out / "metrics.json").read_text())
    assert m["interrupted"]["run"] == RUN and m["interrupted"]["error"].startswith(
        "KeyboardInterrupt" if signum == signal.SIGINT else "SystemExit: 143 (SIGTERM)")


def test_written_files_follow_the_umask_and_missing_folders_are_refused(tmp_path):
    """Atomic writes are readable as any other file the user writes; the rig CLIs refuse a folder typo."""
    from src.data.atomic import write_text

    write_text(tmp_path / "a.json", "{}")
    mask = os.umask(0)
    os.umask(mask)
    assert (tmp_path / "a.json").stat().st_mode & 0o777 == 0o666 & ~mask
    for cli in (["src.rig.hardware", "--rig", "emulated", "snapshot"], ["src.rig.sim", "render"]):
        done = subprocess.run([sys.executable, "-m", *cli, str(tmp_path / "no" / "x.png")], cwd=ROOT,
                              capture_output=True, text=True, timeout=60)
        assert done.returncode == 2 and "does not exist" in done.stderr and not (tmp_path / "no").exists()
