"""The training benchmark: the controller and the reconstructors, both precisions, on synthetic inputs of real size."""

from __future__ import annotations

import json

from src.bench import training


def test_training_bench_times_every_network_at_both_precisions(tmp_path):
    report = training.main(rounds=1, steps=1, out=tmp_path / "training.json")
    assert set(report["networks"]) == {"controller", "controller_unpooled", "reconstructor"}
    for figures in report["networks"].values():
        assert figures["fp32_s_per_step"] > 0 and figures["bf16_s_per_step"] > 0
        assert abs(figures["bf16_speedup"] - figures["fp32_s_per_step"] / figures["bf16_s_per_step"]) < 0.02
    written = json.loads((tmp_path / "training.json").read_text())
    assert written["networks"] == report["networks"] and "machine" in written
