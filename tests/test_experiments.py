"""Experiments end to end on the sim: every conf/exp/* on the smoke profile, user targets, failures,
interruption, partial results after a kill, the metrics and the summary."""

from __future__ import annotations

import csv
import json
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from src.config import ROOT, load_params, load_rig_config
from src.control import TargetError
from src.data.atomic import write_png
from src.experiments import metrics as M
from src.experiments.outputs import STEP_FIELDS
from src.experiments.runner import ExperimentError, run_experiment
from src.experiments.summary import build_summary, paired_finals, paired_tip_errors, perception_phrase
from src.rig.sim import SimRig
from tests.test_experiments_support import EXPERIMENTS, RecordingSim, experiment_config

pytest_plugins = ["tests.test_experiments_support"]  # tiny_models, smoke_suite: one copy for every module

REQUIRED = {"final_nmse_mean", "final_nmse_std", "final_tip_error_mm_mean", "steps_to_90pct"}


def test_the_pipeline_and_the_report_cover_every_experiment_conf_exp_defines():
    from src.experiments.summary_sections import SECTIONS

    assert set(EXPERIMENTS) >= {"structural", "repeatability", "ablation", "perturbation", "payload", "mask_loss",
                                "baseline"}
    assert sorted(load_params("evaluate", ROOT / "params.yaml")["experiments"]) == EXPERIMENTS
    assert sorted(name for _, name, _ in SECTIONS) == EXPERIMENTS


@pytest.mark.parametrize("exp", EXPERIMENTS)
def test_every_experiment_config_runs_on_the_smoke_profile(smoke_suite, exp):
    out = smoke_suite["experiments"] / exp
    m = json.loads((out / "metrics.json").read_text())
    assert m["experiment"] == exp and m["rig"] == "sim" and m["steps"] == 2
    assert m["runs_planned"] > 0 and m["runs_finished"] == m["runs_planned"], m["failed_runs"]
    series = {v if c == "nominal" else f"{v}:{c}" for v in m["variants"] for c in m["conditions"]}
    assert set(m["results"]) == series
    assert m["targets_by_n"] == {"2": len(m["postures"])}  # every target of the smoke profile is at N = 2
    for by_n in m["results"].values():
        assert set(by_n) == {"2"}  # the smoke profile runs N = 2
        assert REQUIRED <= set(by_n["2"]) and np.isfinite(by_n["2"]["final_nmse_mean"])
        assert by_n["2"]["final_tip_error_mm_mean"] is not None
    with (out / "steps.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 3 * m["runs_planned"]  # steps 0..2 of every run
    assert {float(v) for r in rows for v in r["volts"].split(";")} <= set(np.arange(0, 5.0001, 1e-3).round(3))
    assert len(list((out / "runs").iterdir())) == m["runs_planned"]
    for run in (out / "runs").iterdir():
        assert {"steps.csv", "overlay_first.png", "overlay_final.png", "summary.json"} <= {p.name for p in
                                                                                             run.iterdir()}
    assert len(list((out / "curves").glob("*.csv"))) == len(series)
    assert (out / "figures" / "nmse.png").is_file()


def test_conditions_change_the_scene_and_masks_can_be_dropped(smoke_suite):
    pert = json.loads((smoke_suite["experiments"] / "perturbation" / "metrics.json").read_text())
    assert pert["conditions"] == ["nominal", "lighting", "obstacle", "affine"]
    steps = list(csv.DictReader((smoke_suite["experiments"] / "perturbation" / "steps.csv").open()))
    first = {r["condition"]: float(r["mse"]) for r in steps if r["step"] == "0" and r["posture"] == "twisted"}
    assert len(set(first.values())) == 4  # each condition shows the robot differently at the same voltages
    floors = {s: by_n["2"]["condition_floor_nmse_mean"] for s, by_n in pert["results"].items()}
    assert all(v is None for s, v in floors.items() if ":" not in s)  # nominal: the noise floor is the floor
    noise = {s: by_n["2"]["noise_floor_nmse_mean"] for s, by_n in pert["results"].items()}
    scene = {s: by_n["2"]["scene_change_nmse_mean"] for s, by_n in pert["results"].items()}
    # every perturbation changes the scene only: scored against the target captured again under it, its floor is
    # that capture's own noise, while against the nominal target the scene alone would stand far above it
    assert all(v == noise[s] for s, v in floors.items() if ":" in s)
    assert all(v > 10 * noise[s] for s, v in scene.items() if ":" in s)
    assert all(v is None for s, v in scene.items() if ":" not in s)
    mask = list(csv.DictReader((smoke_suite["experiments"] / "mask_loss" / "steps.csv").open()))
    filled = {r["variant"]: int(r["channels_filled"]) for r in mask if r["step"] == "1"}
    assert filled == {"with_reconstruction": 2, "without_reconstruction": 0,  # one channel per module, N = 2
                      "ours_with_reconstruction": 2, "ours_without_reconstruction": 0,
                      "ours_backtrack_with_reconstruction": 2}
    base = json.loads((smoke_suite["experiments"] / "baseline" / "metrics.json").read_text())
    assert base["probe_captures"] == {"ibvs_broyden": 6}


def test_summary_puts_every_figure_beside_the_papers(smoke_suite, tmp_path):
    md = tmp_path / "summary.md"
    text = build_summary(smoke_suite["experiments"], md, tmp_path / "figures")
    for row in ("5-module final error", "5-module twisted, 5 trials", "convergence", "augmentation ablation",
                "perturbation: lighting", "perturbation: obstacle", "perturbation: affine", "payload 500 g",
                "mask loss", "data capture", "training", "N = 1 final NMSE [95 % interval] (the metric",
                "N ≥ 2: ours below paper",
                "repeatability (N=2, twisted)", "lighting (N=2", "lighting, shape: final tip error",
                "payload, shape: final tip error"):
        assert f"| {row}" in text
    for heading in ("Structural", "Repeatability", "Augmentation ablation", "Visual perturbations", "Payload",
                    "Mask loss", "Baseline"):
        assert f"## {heading}" in text
    assert re.search(r"runs finished, \d+ steps held on a module miscount", text)
    structural = json.loads((smoke_suite["experiments"] / "structural" / "metrics.json").read_text())["results"]
    for by_n in structural.values():
        for n, r in by_n.items():  # every module's end point, split by view axis
            plane, depth = r["final_end_error_plane_mm_by_module"], r["final_end_error_depth_mm_by_module"]
            assert len(plane) == len(depth) == int(n)
    assert "module end error mm, image plane / depth" in text
    assert "*Not run.*" not in text
    assert "## Ours against the paper's method" in text and "Per-module breakdown" in text
    assert re.search(r"\| lighting \(N = 2\): NMSE and tip error ≤ 1\.5× nominal, paired \| \d\.\d\d vs", text)  # goals
    assert "Final normalized MSE by target posture" in text
    assert "Final normalized MSE per trial: ours: " in text and "; paper: " in text  # per series, not mixed
    assert "| series | N | twisted | rightward |" in text  # columns in the config's order
    for name in ("structural_nmse_ours", "structural_nmse_paper", "structural_overlays_ours", "ablation_final",
                 "perturbation_overlays",
                 "payload_nmse", "mask_loss_nmse", "baseline_final"):
        assert f"(figures/{name}.png)" in text and (tmp_path / "figures" / f"{name}.png").stat().st_size > 1000
    assert "N=2: no 5-module runs" in text  # the smoke profile says so instead of claiming the 5-module figure
    assert "≤ 1.5× nominal (against the target captured under lighting; the scene alone adds" in text
    assert "(under payload the target's own voltages already give NMSE" in text  # a load: the nominal target
    assert "× the network's step toward the current masks themselves (the null step)" in text  # from its config.yaml


def test_perception_phrase_names_the_exceptions():
    learned = [{"variants": ["ours", "paper"], "perception": {"ours": "learned", "paper": "learned"}},
               {"variants": ["paper", "ibvs_broyden"], "perception": "learned"}]  # `perception=learned` for the run
    assert perception_phrase(learned) == "learned for every variant"
    mixed = [*learned, {"variants": ["ours"], "perception": "oracle"}]
    assert perception_phrase(mixed) == "learned for `ibvs_broyden`, `ours`, `paper`; oracle for `ours`"


def test_steps_to_90pct_and_aggregation():
    assert M.steps_to_fraction([1.0, 0.5, 0.2, 0.1, 0.1]) == 3  # 90 % of the 0.9 reduction = 0.81
    assert M.steps_to_fraction([1.0, 0.12, 0.1]) == 1
    assert M.steps_to_fraction([1.0, 1.1, 1.2]) is None
    runs = [{"status": "finished", "series": "paper", "n_modules": 3, "nmse_curve": c, "final_nmse": c[-1],
             "final_tip_error_mm": tip, "final_backbone_error_mm": 1.0, "final_iou_mean": 0.5,
             "noise_floor_nmse": 0.05, "initial_mse": 100.0} for c, tip in (([1.0, 0.4, 0.2], 10.0),
                                                                            ([1.0, 0.6, 0.4], 20.0))]
    runs.append({**runs[0], "status": "failed"})
    r = M.aggregate(runs)["paper"]["3"]
    assert r["runs"] == 2 and r["final_nmse_mean"] == pytest.approx(0.3)
    assert r["final_nmse_std"] == pytest.approx(np.std([0.2, 0.4], ddof=1), abs=1e-4)
    assert r["final_tip_error_mm_mean"] == 15.0 and r["steps_to_90pct"] == 2


def test_ours_and_paper_are_compared_on_the_postures_both_finished():
    def run(series: str, posture: str, nmse: float, status: str = "finished", condition: str = "nominal") -> dict:
        return {"series": series, "n_modules": 4, "posture": posture, "trial": 0, "status": status,
                "condition": condition, "final_nmse": nmse}

    runs = [run("ours", "twisted", 0.4), run("ours", "forward", 1.0), run("ours", "leftward", 0.2),
            run("paper", "twisted", 0.6), run("paper", "forward", None, "failed"), run("paper", "leftward", 0.4),
            run("paper:dim", "leftward", 0.1, condition="dim")]
    # forward failed for paper, so it leaves ours' mean too; the dim-light run is another series
    assert paired_finals({"runs": runs}, "ours", "paper") == {4: (pytest.approx(0.3), pytest.approx(0.5), 2)}
    assert paired_finals({"runs": runs[:3]}, "ours", "paper") == {}


def test_a_perturbed_shape_is_compared_with_nominal_on_the_postures_both_finished():
    def run(series: str, posture: str, tip: float | None, status: str = "finished") -> dict:
        return {"series": series, "n_modules": 5, "posture": posture, "trial": 0, "status": status,
                "final_tip_error_mm": tip}

    runs = [run("ours", "twisted", 80.0), run("ours", "rightward", 200.0), run("ours", "leftward", 60.0),
            run("ours:affine", "twisted", 100.0), run("ours:affine", "rightward", None, "failed"),
            run("ours:affine", "leftward", 40.0)]
    assert paired_tip_errors({"runs": runs}, "ours:affine", "ours", 5) == (70.0, 70.0, 2)  # rightward left out
    assert paired_tip_errors({"runs": runs}, "ours:affine", "ours", 3) is None
    # the other series from another experiment (mask loss against structural): its own series name, same pairing
    masked = [run("ours_with_reconstruction", "twisted", 90.0), run("ours_with_reconstruction", "rightward", 10.0)]
    assert paired_tip_errors({"runs": masked}, "ours_with_reconstruction", "ours", 5, exp_b={"runs": runs}) == \
        (50.0, 140.0, 2)
    assert paired_tip_errors({"runs": masked}, "ours_with_reconstruction", "ours", 5) is None


def test_user_target_voltages_set_the_module_count(tiny_models, tmp_path):
    cfg = experiment_config("structural", tiny_models, tmp_path / "out", "target.voltages=[[4,0,1],[0,1,4]]")
    m = run_experiment(cfg)
    assert set(m["results"]["paper"]) == {"2"} and m["postures"] == ["custom"]
    assert (tmp_path / "out" / "targets" / "n2_custom.png").is_file()
    with pytest.raises(ValueError, match="target.voltages"):
        run_experiment(experiment_config("structural", tiny_models, tmp_path / "bad", "target.voltages=[[6,0,0]]"))


def test_user_target_image(tiny_models, tmp_path, clean_cfg):
    with SimRig(clean_cfg, 3) as rig:
        frame = rig.step([[0, 2, 4]] * 3)
    write_png(tmp_path / "target.png", frame.image)
    write_png(tmp_path / "target_labels.png", frame.labels)
    cfg = experiment_config("structural", tiny_models, tmp_path / "out", f"target.image={tmp_path / 'target.png'}",
                            f"target.labels={tmp_path / 'target_labels.png'}")
    m = run_experiment(cfg)
    assert set(m["results"]["paper"]) == {"3"} and m["runs_finished"] == 3  # ours, ours_backtrack and paper
    assert [f["run"].split("_n")[0] for f in m["failed_runs"]] == ["ours_2view"]  # a file has no side view
    assert "side view" in m["failed_runs"][0]["error"]
    assert m["results"]["paper"]["3"]["final_tip_error_mm_mean"] is None  # no ground truth for a file target
    assert m["noise_floor_mse"] == {}
    # the learned perception (here: untrained segmenters that find nothing) must say so, not guess
    learned = experiment_config("structural", tiny_models, tmp_path / "l", f"target.image={tmp_path / 'target.png'}",
                                "perception=learned")
    with pytest.raises(TargetError, match="0 modules detected"):
        run_experiment(learned)
    both = experiment_config("structural", tiny_models, tmp_path / "b", f"target.image={tmp_path / 'target.png'}",
                             "target.voltages=[[1,1,1]]")
    with pytest.raises(ValueError, match="not both"):
        run_experiment(both)
    write_png(tmp_path / "small.png", frame.image[::2, ::2])
    before = (tmp_path / "out" / "metrics.json").read_text()
    small = experiment_config("structural", tiny_models, tmp_path / "out", f"target.image={tmp_path / 'small.png'}")
    with pytest.raises(TargetError, match=r"small.png: \d+x\d+ px, but rig=sim captures"):
        run_experiment(small)
    assert (tmp_path / "out" / "metrics.json").read_text() == before  # a bad input wipes no earlier results


def test_a_failed_run_is_recorded_and_the_experiment_goes_on(tiny_models, tmp_path, clean_cfg):
    rigs = []

    def factory(cfg, n):
        # captures 0-3 are the two targets; the first run's steps 2 and 3 see one module fewer
        rigs.append(RecordingSim(cfg, n, hide_at={5, 6}))
        return rigs[-1]

    cfg = experiment_config("structural", tiny_models, tmp_path / "out", "exp.module_counts=[2]",
                            "exp.postures=[rightward,leftward]", "steps=4", "max_skipped_steps=2",
                            "only_variants=[paper]")
    with pytest.raises(ExperimentError, match="1 of 2 runs failed"):
        run_experiment(cfg, rig_factory=factory, raise_on_failure=True)
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert m["runs_finished"] == 1 and len(m["failed_runs"]) == 1 and m["steps_skipped"] == 1
    assert "max_skipped_steps = 2" in m["failed_runs"][0]["error"]
    assert m["results"]["paper"]["2"]["runs"] == 1
    failed = json.loads((tmp_path / "out" / "runs" / "paper_n2_rightward_t0" / "summary.json").read_text())
    assert failed["status"] == "failed" and failed["skipped_steps"] == 1
    assert not rigs[0].sent[-1].any()


def test_experiments_average_frames_and_report_the_lower_noise_floor(tiny_models, tmp_path):
    floors, frames = {}, []

    def factory(cfg, n):
        frames.append(cfg["frames_per_capture"])
        return SimRig(cfg, n)

    for k in (16, 1):  # 16: conf/config.yaml
        cfg = experiment_config("structural", tiny_models, tmp_path / f"k{k}", f"frames_per_capture={k}",
                                "only_variants=[paper]")
        run_experiment(cfg, rig_factory=factory)
        metrics = json.loads((tmp_path / f"k{k}" / "metrics.json").read_text())
        assert metrics["frames_per_capture"] == k and metrics["gains"] == {"paper": 0.5}
        floors[k] = metrics["noise_floor_mse"]["n1_rightward"]
    assert frames == [16, 1]
    assert experiment_config("structural", tiny_models, tmp_path)["frames_per_capture"] == 16
    assert "frames_per_capture" not in load_rig_config("sim")  # data capture: one frame per image
    with pytest.raises(ValueError, match="frames_per_capture: invalid value 0"):
        run_experiment(experiment_config("structural", tiny_models, tmp_path / "bad", "frames_per_capture=0"))
    assert floors[1] > 6 * floors[16] > 0  # σ/4: MSE /16, less the 8-bit rounding that stays


@pytest.mark.parametrize("error", [KeyboardInterrupt, RuntimeError])
def test_rig_vents_when_interrupted_mid_experiment(tiny_models, tmp_path, clean_cfg, error):
    rigs = []

    class Interrupted(RecordingSim):
        settles = 0

        def settle(self):
            Interrupted.settles += 1
            if Interrupted.settles == 5:  # target (1), then the run's steps 0, 1, 2 and here step 3
                raise error("operator pressed Ctrl-C" if error is KeyboardInterrupt else "rig fault")
            super().settle()

    def factory(cfg, n):
        rigs.append(Interrupted(cfg, n))
        return rigs[-1]

    cfg = experiment_config("structural", tiny_models, tmp_path / "out", "steps=6", "only_variants=[paper]")
    with pytest.raises(error):
        run_experiment(cfg, rig_factory=factory)
    rig = rigs[0]
    assert rig.sent[-1].tolist() == [[0.0, 0.0, 0.0]] and rig._renderer is None  # vented and closed
    assert any(v.any() for v in rig.sent)  # it was pressurized before
    summary = json.loads((tmp_path / "out" / "runs" / "paper_n1_rightward_t0" / "summary.json").read_text())
    assert summary["status"] == "interrupted" and summary["steps_done"] == 2
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert [f["run"] for f in metrics["failed_runs"]] == ["paper_n1_rightward_t0"]  # the stop is on the record
    assert metrics["failed_runs"][0]["error"].startswith(error.__name__) and metrics["runs_finished"] == 0
    assert len(list(csv.DictReader((tmp_path / "out" / "steps.csv").open()))) == 3


def test_partial_results_survive_a_kill(tiny_models, tmp_path):
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "src.run_experiment", "exp=structural", f"models_dir={tiny_models}",
           f"out_dir={out}", "perception=oracle", "steps=30", "tracking=false", "exp.module_counts=[1]",
           "exp.postures=[rightward,leftward]", "exp.variants.paper.reconstruct=false", "only_variants=[paper]"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})
    second = out / "runs" / "paper_n1_leftward_t0" / "steps.csv"
    deadline = time.monotonic() + 180
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            # 4 steps in the run's own file: the experiment's file, appended right after it, holds at least 3
            if second.is_file() and len(second.read_text().splitlines()) >= 5:
                break
            time.sleep(0.2)
        assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
        assert second.is_file(), "the second run never started"
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    m = json.loads((out / "metrics.json").read_text())  # complete JSON, rewritten after the first run
    assert m["runs_finished"] == 1 and set(m["results"]["paper"]) == {"1"}
    with (out / "steps.csv").open() as f:
        lines = f.read().splitlines()
    rows = list(csv.reader(lines))
    assert rows[0] == STEP_FIELDS and all(len(r) == len(STEP_FIELDS) for r in rows[1:-1])
    done = [r for r in rows[1:] if len(r) == len(STEP_FIELDS) and r[0] == "paper_n1_leftward_t0"]
    assert len(done) >= 3  # the killed run kept its finished steps
    assert (out / "runs" / "paper_n1_leftward_t0" / "overlay_first.png").is_file()
    assert not (out / "runs" / "paper_n1_leftward_t0" / "summary.json").exists()


def test_evaluate_reads_its_params_section(tmp_path, tiny_models):
    from tests.test_experiments_support import smoke_params

    params = load_params("evaluate", smoke_params(tmp_path / "params.yaml", tiny_models))
    assert params["profile"] == "smoke" and params["perception"] == "oracle" and "steps=2" in params["overrides"]


def test_hardware_rig_prompts_for_each_set_up_and_warps_feedback_in_software(monkeypatch, clean_cfg):
    from src.config import deep_merge
    from src.experiments.conditions import RigPool
    from src.rig.feedback import WarpedFeedback

    prompts, vented = [], []

    def operator(text=""):
        prompts.append(text)
        vented.append(not opened or not opened[-1].sent or not opened[-1].sent[-1].any())
        return ""

    monkeypatch.setattr("builtins.input", operator)
    affine = {"tx_px": 15, "ty_px": 25, "rot_deg": 30, "ref_width_px": 1920}
    conditions = {"nominal": {}, "lighting": {"scene": {"light_gain": 0.9}, "instructions": "Dim the light."},
                  "obstacle": {"scene": {"obstacle": {"pos_mm": [0, 0, -600], "size_mm": [50, 50, 50]}},
                               "instructions": "Place an object."},
                  "affine": {"scene": {"feedback_affine": affine}, "instructions": None}}
    opened = []

    def factory(cfg, n):  # the physical robot: the same one whatever the condition
        assert cfg["kind"] == "hardware" and cfg["scene"] == clean_cfg["scene"]
        opened.append(RecordingSim(clean_cfg, n))
        return opened[-1]

    pool = RigPool({**clean_cfg, "kind": "hardware"}, conditions, factory)
    try:
        pool.get(2, "nominal").step([[1, 2, 3]] * 2)
        pool.get(2, "lighting").step([[1, 2, 3]] * 2)  # left pressurised: the next prompt vents first
        pool.get(2, "obstacle")
        warped = pool.get(2, "affine")
        pool.get(2, "nominal")
        pool.get(3, "nominal")
        assert len(opened) == 2 and isinstance(warped, WarpedFeedback) and warped.inner is opened[0]
        # each condition's set-up is undone before the next one's, so none piles on another
        assert [p.split(" ", 3)[:3] for p in prompts] == [
            ["Mount", "the", "2-module"], ["[lighting]", "Dim", "the"], ["[obstacle]", "Restore", "the"],
            ["[affine]", "Restore", "the"], ["[nominal]", "Restore", "the"], ["Mount", "the", "3-module"]]
        assert "Then: Place an object." in prompts[2] and "Then" not in prompts[3] and all(vented)
        assert not opened[0].sent[-1].any() and opened[0]._renderer is None  # closed (vented) when N changed
    finally:
        pool.close()
    volts = [[0, 2, 4]] * 2
    with RecordingSim(clean_cfg, 2) as plain:
        soft = WarpedFeedback(plain, affine).step(volts)
    with SimRig(deep_merge(clean_cfg, {"scene": {"feedback_affine": affine}}), 2) as sim:
        native = sim.step(volts)
    assert np.abs(soft.image.astype(int) - native.image).mean() < 0.5
    assert (soft.labels == native.labels).mean() > 0.999


def test_scene_only_conditions_are_scored_against_the_target_seen_under_them(clean_cfg):
    from src.config import deep_merge
    from src.experiments.single_run import scored_target
    from src.experiments.targets import Target, capture_target

    affine = {"tx_px": 15, "ty_px": 25, "rot_deg": 30, "ref_width_px": 1920}
    volts = np.array([[0, 2, 4], [3, 0, 1]], float)
    with SimRig(clean_cfg, 2) as nominal_rig:
        target = capture_target(nominal_rig, "p", volts, [0])
    load = {"physics": {"payload_kg": 0.5}}
    assert scored_target(None, clean_cfg, load, target, [1]) is target  # a load: the nominal shape is the goal
    assert scored_target(None, clean_cfg, {}, target, [1]) is target
    dim = {"scene": {"light_gain": 0.9}}
    with SimRig(deep_merge(clean_cfg, dim), 2) as dim_rig:
        seen = scored_target(dim_rig, clean_cfg, dim, target, [1])
    assert seen.posture == "p" and np.array_equal(seen.volts, volts) and seen.noise_mse is not None
    assert seen.frame.image.mean() < 0.95 * target.frame.image.mean()  # the same pose, captured in the dimmer scene
    picture = Target("custom", 2, target.frame, None, None)  # an image target has no pose to capture again
    assert scored_target(None, clean_cfg, dim, picture, [1]) is picture
    warped = scored_target(None, clean_cfg, {"scene": {"feedback_affine": affine}}, picture, [1])
    assert warped.frame.image.shape == picture.frame.image.shape
    assert not np.array_equal(warped.frame.image, picture.frame.image)


def test_a_conditions_feedback_affine_is_found_on_every_rig_kind(clean_cfg):
    from src.experiments.conditions import condition_feedback_affine

    affine = {"tx_px": 15, "ty_px": 25, "rot_deg": 30, "ref_width_px": 1920}
    warped = {"scene": {"feedback_affine": affine}}
    assert clean_cfg["kind"] == "sim" and condition_feedback_affine(clean_cfg, warped) == affine
    assert condition_feedback_affine(clean_cfg, {"scene": {"light_gain": 0.9}}) is None
    assert condition_feedback_affine({"kind": "emulated", "sim": clean_cfg}, warped) == affine  # the sim's camera
    assert condition_feedback_affine({**clean_cfg, "kind": "hardware"}, warped) == affine  # warped in software


def test_tip_error_splits_into_image_plane_and_depth_and_volt_errors_go_by_module():
    from src.experiments.metrics import module_volt_errors, tip_error_split_mm

    target = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -100.0]])
    actual = np.array([[0.0, 0.0, 0.0], [3.0, 12.0, -104.0]])  # the camera looks along +y
    plane, depth = tip_error_split_mm(target, actual)
    assert plane == pytest.approx(5.0) and depth == pytest.approx(12.0)
    assert module_volt_errors("1.0;2.0;3.0;0.0;0.0;0.0", "1.0;2.0;4.0;3.0;3.0;3.0") == [0.333, 3.0]  # rounded
    assert module_volt_errors("", "1;2;3") is None


def test_module_end_errors_split_by_chain_position():
    from src.experiments.metrics import module_end_errors_split_mm

    target = np.zeros((5, 3))  # base + 2 modules of 2 segments
    actual = np.zeros((5, 3))
    actual[1] = [9.0, 9.0, 9.0]  # a mid-module point: not a module's end
    actual[2] = [3.0, -12.0, 4.0]
    actual[4] = [0.0, 7.0, 0.0]
    plane, depth = module_end_errors_split_mm(target, actual, 2)
    assert plane == [5.0, 0.0] and depth == [12.0, 7.0]
    with pytest.raises(ValueError, match="3 modules"):
        module_end_errors_split_mm(target, actual, 3)


def test_noise_streams_of_targets_and_runs_never_coincide():
    from src.experiments.plan import run_seed, scored_seed, target_seed

    fronts = [target_seed(0, n, p) for n in range(1, 6) for p in range(10)]
    fronts += [scored_seed(0, n, p, c) for n in range(1, 6) for p in range(10) for c in range(8)]
    fronts += [run_seed(0, n, p, t, c) for n in range(1, 6) for p in range(10) for t in range(12) for c in range(8)]
    streams = fronts + [[*f, 1] for f in fronts]  # each camera's side stream (SimRig.reseed)
    states = {tuple(np.random.SeedSequence(s).generate_state(4)) for s in streams}
    assert len(states) == len(streams)  # trial 7 once shared the target's streams


def test_a_one_camera_rig_leaves_the_two_view_variant_out_unless_it_is_named(tiny_models, tmp_path, clean_cfg,
                                                                              monkeypatch, caplog):
    monkeypatch.setattr("builtins.input", lambda text="": "")
    factory = lambda cfg, n: RecordingSim(clean_cfg, n)  # noqa: E731 (the robot on the frame)
    cfg = experiment_config("structural", tiny_models, tmp_path / "out", "rig=hardware")
    m = run_experiment(cfg, rig_factory=factory)
    assert m["variants"] == ["ours", "ours_backtrack", "paper"] and m["runs_finished"] == 3
    assert "ours_2view" in caplog.text
    named = experiment_config("structural", tiny_models, tmp_path / "named", "rig=hardware",
                              "only_variants=[ours,ours_2view]")
    with pytest.raises(ValueError, match="needs a second camera; rig=hardware has none"):
        run_experiment(named, rig_factory=factory)
    assert not (tmp_path / "named").exists()
