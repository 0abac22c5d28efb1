"""Verdicts that hold: seeded random targets, bootstrap intervals over targets, paired differences, three words."""

from __future__ import annotations

import numpy as np
import pytest

from src.experiments import metrics as M
from src.experiments.config import compose_config
from src.experiments.summary_goals import goal_rows
from src.experiments.summary_sections import structural_variants
from src.experiments.summary_tables import paired_table, posture_table
from src.experiments.targets import random_targets
from src.experiments.validate import validate


def run(series: str, posture: str, final: float, n: int = 5, trial: int = 0, status: str = "finished") -> dict:
    return {"series": series, "posture": posture, "n_modules": n, "trial": trial, "status": status,
            "condition": "nominal", "final_nmse": final, "final_tip_error_mm": 100 * final}


def test_the_interval_covers_the_mean_and_narrows_with_more_targets():
    rng = np.random.default_rng(0)
    few, many = rng.normal(0.3, 0.1, 5), rng.normal(0.3, 0.1, 80)
    lo5, hi5 = M.bootstrap_ci(few)
    lo80, hi80 = M.bootstrap_ci(many)
    assert lo5 < few.mean() < hi5 and lo80 < many.mean() < hi80
    for (lo, hi), v in (((lo5, hi5), few), ((lo80, hi80), many)):  # ≈ ±1.96 standard errors of the mean
        assert 0.6 < (hi - lo) / (2 * 1.96 * v.std() / np.sqrt(len(v))) < 1.3
    assert M.bootstrap_ci(many) == [lo80, hi80]
    assert M.bootstrap_ci([0.2]) == [0.2, 0.2] and M.bootstrap_ci([]) is None
    assert M.bootstrap_ci([0.1, None, float("nan"), 0.3]) == M.bootstrap_ci([0.1, 0.3])


def test_the_three_words_follow_the_interval_against_its_line():
    assert M.interval_verdict([0.20, 0.24], 0.25) == "met"
    assert M.interval_verdict([0.26, 0.30], 0.25) == "missed"
    assert M.interval_verdict([0.22, 0.28], 0.25) == M.NOISE
    assert M.interval_verdict([0.40, 0.45], 0.30, below=False) == "met"  # a line to stay above
    assert M.interval_verdict([0.10, 0.20], 0.30, below=False) == "missed"
    assert M.interval_verdict(None, 0.25) is None
    assert M.combined_verdict(["met", M.NOISE, "missed"]) == "missed"  # criteria that must all hold
    assert M.combined_verdict(["met", None, M.NOISE]) == M.NOISE
    assert M.combined_verdict(["met", None]) is None and M.combined_verdict([]) is None
    assert M.combined_verdict(["met", "met"]) == "met"


def test_a_paired_difference_uses_only_targets_both_finished_and_averages_trials():
    a = [run("ours", "twisted", 0.2, trial=0), run("ours", "twisted", 0.4, trial=1), run("ours", "forward", 0.5),
         run("ours", "random_00", 0.1, status="failed")]
    b = [run("paper", "twisted", 0.5), run("paper", "forward", 0.6), run("paper", "random_00", 0.9)]
    d = M.paired_difference(a, b)
    assert d["targets"] == 2 and d["mean"] == pytest.approx(((0.3 - 0.5) + (0.5 - 0.6)) / 2)
    assert d["ci95"][0] <= d["mean"] <= d["ci95"][1]
    assert M.paired_difference(a, b, scale_b=0.5)["mean"] == pytest.approx(((0.3 - 0.25) + (0.5 - 0.3)) / 2)
    assert M.paired_difference(a, []) is None


def test_aggregate_gives_each_mean_its_interval_and_target_count():
    runs = [{**run("ours", p, v), "nmse_curve": [1.0, v], "final_backbone_error_mm": 1.0, "final_iou_mean": 0.9,
             "noise_floor_nmse": 0.01, "initial_mse": 100.0}
            for p, v in (("twisted", 0.2), ("forward", 0.4), ("random_00", 0.3), ("random_01", 0.5))]
    r = M.aggregate(runs)["ours"]["5"]
    assert r["targets"] == 4 and r["final_nmse_mean"] == pytest.approx(0.35)
    lo, hi = r["final_nmse_ci95"]
    assert 0.2 <= lo < 0.35 < hi <= 0.5
    assert r["final_tip_error_mm_ci95"] == [round(100 * lo, 4), round(100 * hi, 4)]


def test_structural_scores_seeded_random_targets_beside_the_named_postures():
    cfg = compose_config(["exp=structural"])
    validate(cfg)
    plan = random_targets(cfg["exp"], float(cfg["rig"]["v_max"]))
    per_n = cfg["exp"]["random_targets"]["per_n"]
    assert min(per_n.values()) >= 15 and per_n[5] > per_n[1] and len(plan) == sum(per_n.values())
    again = random_targets(cfg["exp"], float(cfg["rig"]["v_max"]))  # seeded
    assert all(a[:2] == b[:2] and np.array_equal(a[2], b[2]) for a, b in zip(plan, again, strict=True))
    n5 = [t for t in plan if t[0] == 5]
    assert [t[1] for t in n5] == [f"random_{i:02d}" for i in range(per_n[5])]
    volts = np.stack([t[2] for t in n5])
    assert volts.shape == (per_n[5], 5, 3) and volts.min() >= 0 and volts.max() <= cfg["rig"]["v_max"]
    assert len({tuple(v.ravel()) for v in volts}) == per_n[5]
    fewer = random_targets({**cfg["exp"], "random_targets": {**cfg["exp"]["random_targets"], "per_n": 19}}, 5.0)
    assert [t[1] for t in fewer if t[0] == 5] == [f"random_{i:02d}" for i in range(19)]  # one count for every N
    fewer_n5 = [t for t in fewer if t[0] == 5]
    assert all(np.array_equal(a[2], b[2]) for a, b in zip(fewer_n5, n5[:19], strict=True))  # more only appends
    other = random_targets({**cfg["exp"], "random_targets": {**cfg["exp"]["random_targets"], "seed": 0}}, 5.0)
    assert not np.allclose(other[0][2], plan[0][2])  # the captures' seed (0) draws other poses: never trained on
    assert random_targets(compose_config(["exp=payload"])["exp"], 5.0) == []


@pytest.mark.parametrize("bad, field", [({"per_n": -1, "seed": 2, "coherence": [0, 1]}, "per_n"),
                                        ({"per_n": {5: -2}, "seed": 2, "coherence": [0, 1]}, "per_n"),
                                        ({"per_n": {"five": 3}, "seed": 2, "coherence": [0, 1]}, "per_n keys"),
                                        ({"per_n": 3, "seed": 2, "coherence": [0.8, 0.2]}, "coherence"),
                                        ({"per_n": 3, "seed": 2}, "random_targets must be")])
def test_a_bad_random_target_setting_is_refused_by_name(bad, field):
    cfg = compose_config(["exp=structural"])
    cfg["exp"]["random_targets"] = bad
    with pytest.raises(ValueError, match=field):
        validate(cfg)


def test_the_report_pairs_targets_and_folds_random_ones_into_one_column():
    runs = [run(s, p, v, n=n) for n in (1, 5) for s, off in (("ours", 0.0), ("paper", 0.2))
            for p, v in (("twisted", 0.2 + off), ("random_00", 0.3 + off), ("random_01", 0.1 + off))]
    table = paired_table({"runs": runs}, [("ours", "paper")])
    assert table[0] == "| a − b | N = 1 | N = 5 |"
    assert table[2].startswith("| ours − paper | -0.200 [-0.200, -0.200] (3 targets) |")
    rows = posture_table(runs, ["ours"], ["twisted", "random_00", "random_01"])
    assert rows[0] == "| series | N | twisted | random (2, mean) |"
    assert rows[2] == "| ours | 1 | 0.20 | 0.20 |"
    more_at_5 = runs + [run(s, "random_02", 0.5 + off, n=5) for s, off in (("ours", 0.0), ("paper", 0.2))]
    table = paired_table({"runs": more_at_5}, [("ours", "paper")])  # more targets at N = 5 than at N = 1
    assert "(3 targets)" in table[2] and "(4 targets)" in table[2]


def test_a_further_structural_variant_is_shown_and_compared_with_what_it_extends():
    results = dict.fromkeys(["paper", "ours", "ours_servo", "ours_2view_servo", "ours_2view", "ours:dim"], {})
    variants, pairs = structural_variants(results)
    assert variants == ["ours", "ours_2view", "paper", "ours_2view_servo", "ours_servo"]
    assert ("ours_servo", "ours") in pairs and ("ours_2view_servo", "ours_2view") in pairs
    assert ("ours_servo", "paper") in pairs and ("ours", "paper") in pairs
    assert structural_variants({"ours": {}, "paper": {}}) == (["ours", "paper"], [("ours", "paper")])


def test_the_chain_control_goals_judge_each_variant_by_its_interval_and_say_what_did_not_run():
    def res(mean: float, ci: list[float], tip: float = 40.0, tip_ci: tuple = (35.0, 44.0)) -> dict:
        return {"final_nmse_mean": mean, "final_nmse_ci95": ci, "final_nmse_std": 0.01,
                "final_tip_error_mm_mean": tip, "final_tip_error_mm_ci95": list(tip_ci)}
    structural = {"metrics": {"results": {
        "ours": {"1": res(0.04, [0.03, 0.045]), "5": res(0.30, [0.27, 0.33], 60.0, (50.0, 70.0))},
        "ours_backtrack": {"1": res(0.05, [0.04, 0.06]), "5": res(0.26, [0.22, 0.30])}}}, "runs": []}
    # lighting: ours 1.2× its nominal on every target (met by the 1.5× rule); ours_backtrack 2× (missed)
    targets = ("twisted", "forward", "random_00")
    runs = [dict(run(s, p, f), condition=c) for p in targets for s, c, f in (
        ("ours", "nominal", 0.2), ("ours:lighting", "lighting", 0.24),
        ("ours_backtrack", "nominal", 0.2), ("ours_backtrack:lighting", "lighting", 0.4))]
    perturbation = {"metrics": {"results": {s: {"5": res(0.2, [0.19, 0.21])} for s in
                                            ("ours", "ours:lighting", "ours_backtrack", "ours_backtrack:lighting")}},
                    "runs": runs}
    rows = goal_rows({"structural": structural, "perturbation": perturbation})
    assert rows[0] == "| target | `ours` | `ours_backtrack` | `ours_2view` |"
    n1 = next(r for r in rows if r.startswith("| structural N = 1 "))
    assert n1.split(" | ")[1:] == ["0.04 [0.03, 0.04]: **met**", "0.05 [0.04, 0.06]: within noise", "not run |"]
    n5 = next(r for r in rows if r.startswith("| structural N = 5 final NMSE"))
    assert "0.30 [0.27, 0.33]: **missed**" in n5 and "0.26 [0.22, 0.30]: within noise" in n5
    tip = next(r for r in rows if "tip error" in r and r.startswith("| structural"))
    assert "60.0 [50.0, 70.0] mm (≤ 45): **missed**" in tip and "40.0 [35.0, 44.0] mm (≤ 45): **met**" in tip
    lighting = next(r for r in rows if r.startswith("| lighting"))
    assert lighting.split(" | ")[1].endswith("**met**") and lighting.split(" | ")[2].endswith("**missed**")
    assert next(r for r in rows if r.startswith("| obstacle")).endswith("| not run | not run | not run |")
    assert next(r for r in rows if r.startswith("| repeatability")).endswith("| not run | not run | not run |")
