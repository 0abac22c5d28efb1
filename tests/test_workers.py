"""Worker processes: results in input order, the count from PIPELINE_WORKERS, bad counts named."""

from __future__ import annotations

import pytest

from src.core.workers import ENV, ordered_map, threads_per_worker, worker_count


def scale_state(factor: int) -> int:
    return factor


def scaled_abs(factor: int, x: int) -> int:
    return factor * abs(x)


def test_results_come_back_in_input_order_from_several_processes_and_from_one():
    items = [-5, 3, -1, 4, -9, 2]
    assert list(ordered_map(scaled_abs, items, 2, scale_state, 1)) == [5, 3, 1, 4, 9, 2]
    assert list(ordered_map(scaled_abs, items, 1, scale_state, 1)) == [5, 3, 1, 4, 9, 2]
    assert list(ordered_map(scaled_abs, [], 2, scale_state, 1)) == []
    assert list(ordered_map(scaled_abs, items, 2, scale_state, 10)) == [50, 30, 10, 40, 90, 20]  # each one's state


def test_the_count_comes_from_the_environment_and_is_capped_by_the_items(monkeypatch):
    monkeypatch.setenv(ENV, "3")
    assert worker_count() == 3 and worker_count(items=2) == 2 and worker_count(items=0) == 1
    monkeypatch.delenv(ENV)
    assert worker_count() >= 1 and threads_per_worker(1) >= 1
    for bad in ("0", "two", "-1"):
        monkeypatch.setenv(ENV, bad)
        with pytest.raises(ValueError, match=f"{ENV}='{bad}'"):
            worker_count()
