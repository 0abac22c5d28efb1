"""The training-seed study's figures and the params it changes (its run on the smoke profile: test_pipeline)."""

import json

import pytest
import yaml

from src.bench.seeds import SEEDED_STAGES, main, seeded_params, spread, structural_means
from src.config import ROOT


def _means(n1: float, n2: float) -> dict:
    return {"1": {"final_nmse_mean": n1, "final_nmse_ci95": [n1 - 0.02, n1 + 0.02], "targets": 24, "runs": 24},
            "2": {"final_nmse_mean": n2, "final_nmse_ci95": [n2 - 0.04, n2 + 0.06], "targets": 24, "runs": 24}}


def test_spread_is_over_seeds_beside_the_widest_interval_over_targets():
    out = spread({"0": _means(0.06, 0.12), "1": _means(0.08, 0.10), "2": _means(0.07, 0.17)})
    assert out["1"]["min"] == 0.06 and out["1"]["max"] == 0.08 and out["1"]["range"] == 0.02
    assert out["1"]["std"] == pytest.approx(0.01) and out["1"]["seeds"] == 3
    assert out["2"]["range"] == pytest.approx(0.07) and out["2"]["target_ci95_halfwidth_max"] == pytest.approx(0.05)
    assert spread({"0": _means(0.06, 0.12)})["1"]["std"] is None  # one seed has no spread


def test_only_the_chains_training_seeds_change_and_ours_runs_alone():
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    seeded = seeded_params(yaml.safe_load((ROOT / "params.yaml").read_text()), 7)
    changed = {k for k in params if params[k] != seeded[k]}
    assert changed == {*SEEDED_STAGES, "evaluate"}
    assert all(seeded[s]["seed"] == 7 for s in SEEDED_STAGES)
    assert seeded["capture"]["seed"] == params["capture"]["seed"]  # the data and the targets stay
    assert seeded["evaluate"]["overrides"][-2:] == ["only_variants=[ours]", "tracking=false"]


def test_bad_sources_are_refused_by_name(tmp_path):
    with pytest.raises(SystemExit, match="not a rebuilt workspace"):
        main(["--from", str(tmp_path), "--dir", str(tmp_path / "seeds")])
    (tmp_path / "metrics.json").write_text(json.dumps({"results": {"paper": {}}}))
    with pytest.raises(SystemExit, match=r"no results for 'ours' \(it has \['paper'\]\)"):
        structural_means(tmp_path / "metrics.json")
    with pytest.raises(SystemExit, match="does not exist"):
        structural_means(tmp_path / "missing.json")
