"""The README and docs quote reports/ faithfully, stay short, and describe the system as it is."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from src.config import ROOT
from src.docs import BEGIN, DOCS, END, citations, cited_value, stale_figures, write_headline


def test_every_quoted_figure_matches_its_report() -> None:
    assert stale_figures() == []


def test_the_docs_quote_reports() -> None:
    """The checker has something to check: the README cites perception and timing figures."""
    cited = [c for name in DOCS for c in citations(ROOT / name)]
    assert len(cited) >= 5
    readme = (ROOT / "README.md").read_text()
    block = readme.split(BEGIN, 1)[1].split(END, 1)[0]
    assert "`ours`" in block and "noise floor" in block


@pytest.fixture
def workspace(tmp_path: Path) -> Path:
    """A copy of the docs beside the real reports, to be made stale on purpose."""
    for name in DOCS:
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(ROOT / name, tmp_path / name)
    (tmp_path / "reports").symlink_to(ROOT / "reports")
    return tmp_path


def test_a_wrong_citation_is_caught(workspace: Path) -> None:
    readme = workspace / "README.md"
    first = citations(readme)[0]
    text = readme.read_text().splitlines()
    line = text[first.line - 1]
    wrong = f"{float(first.quoted) + 1:.{len(first.quoted.split('.')[1]) if '.' in first.quoted else 0}f}"
    text[first.line - 1] = line.replace(f"{first.quoted}", wrong, 1)
    readme.write_text("\n".join(text) + "\n")
    problems = stale_figures(workspace)
    assert len(problems) == 1 and f"README.md:{first.line}" in problems[0] and wrong in problems[0]


def test_a_wrong_headline_is_caught_and_rewritten(workspace: Path) -> None:
    readme = workspace / "README.md"
    text = readme.read_text()
    head, rest = text.split(BEGIN, 1)
    block, tail = rest.split(END, 1)
    readme.write_text(head + BEGIN + re.sub(r"0\.\d{3}", "0.999", block, count=1) + END + tail)
    assert any("headline table differs" in p for p in stale_figures(workspace))
    assert write_headline(readme, workspace / "reports")
    assert readme.read_text() == text and stale_figures(workspace) == []


def test_a_citation_of_a_missing_key_is_caught(workspace: Path) -> None:
    readme = workspace / "README.md"
    readme.write_text(readme.read_text() + '\n0.5 [↗](reports/segmenters/metrics.json "module.no_such_key")\n')
    assert any("no_such_key" in p for p in stale_figures(workspace))


def test_scaled_keys(tmp_path: Path) -> None:
    report = tmp_path / "r.json"
    report.write_text('{"a": {"b": [0.25, 120.0]}}')
    assert cited_value(report, "a.b.0*100") == 25.0
    assert cited_value(report, "a.b.1/60") == 2.0


def test_sizes() -> None:
    assert (ROOT / "README.md").stat().st_size <= 12_000
    assert (ROOT / "docs/decisions.md").stat().st_size <= 25_000


# Built from pieces so that this file does not match itself.
HISTORY = r"sessions? [0-9]|draws? of the record|the record\s?:|(third|fourth) draw"


def test_no_build_history_in_the_tree() -> None:
    if not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    found = subprocess.run(["git", "grep", "-niE", HISTORY.replace(r"\s?", "")], cwd=ROOT,
                           capture_output=True, text=True)
    assert found.stdout == "", found.stdout


def test_the_headline_says_when_a_row_has_fewer_targets(tmp_path: Path) -> None:
    from src.docs import HEADLINE_ROWS, headline_table

    def result(runs: int) -> dict:
        return {"final_nmse_mean": 0.1, "runs": runs, "final_tip_error_mm_mean": 20.0,
                "final_tip_error_depth_mm_mean": 15.0, "noise_floor_nmse_mean": 0.002}

    named = ["twisted", "forward", "rightward", "leftward", "backward"]
    for experiment in {e for _, e, _ in HEADLINE_ROWS}:
        variants = {v for _, e, v in HEADLINE_ROWS if e == experiment}
        if experiment == "structural":  # 24 targets at N = 1, 37 at N = 5
            targets = {"1": 24, "5": 37}
            metrics = {"postures": named + [f"random_{i:02d}" for i in range(32)], "targets_by_n": targets}
        else:  # the named postures at every N (no targets_by_n: the postures count)
            targets, metrics = {"1": 5, "5": 5}, {"postures": named}
        runs = {"ours": targets["5"] - 1}  # one target lost at N = 5
        metrics |= {"module_counts": [1, 5],
                    "results": {v: {"1": result(targets["1"]), "5": result(runs.get(v, targets["5"]))}
                                for v in variants}}
        (tmp_path / "experiments" / experiment).mkdir(parents=True)
        (tmp_path / "experiments" / experiment / "metrics.json").write_text(json.dumps(metrics))
    table = headline_table(tmp_path)
    assert "| `ours` | 0.100 | 0.100 (36 of 37) |" in table
    assert "| `ours_2view` | 0.100 | 0.100 |" in table
    assert "| `paper_noaug` (5 targets per N) | 0.100 | 0.100 |" in table
