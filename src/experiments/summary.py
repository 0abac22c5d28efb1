"""reports/summary.md: every experiment beside the paper's figures (SPEC §5), met or not, with plots.

Reads what the evaluate stages wrote (reports/experiments/<exp>/metrics.json and runs/*/summary.json)
and, when present, the capture summary and training reports for the timing rows. Each verdict states
its criterion; "not run" and "no finished runs" are said as such. The sections live in summary_sections
(the chain-control targets in summary_goals), the data and tables they share in summary_data, summary_tables
and summary_figures.
"""

from __future__ import annotations

from pathlib import Path

from src.data.atomic import write_text
from src.experiments.summary_data import load_experiment, load_timings, paired_finals, paired_tip_errors
from src.experiments.summary_goals import goals_section
from src.experiments.summary_sections import SECTIONS, experiment_section, intro_section, ours_section, paper_section
from src.experiments.summary_tables import perception_phrase, posture_table

__all__ = ["build_summary", "load_experiment", "paired_finals", "paired_tip_errors", "perception_phrase",
           "posture_table"]


def build_summary(exp_root: Path, out_md: Path, figures: Path, capture_summary: Path | None = None,
                  learning_dir: Path | None = None) -> str:
    """Writes `out_md` (figures under `figures`) and returns its text."""
    exps = {name: load_experiment(exp_root, name) for _, name, _ in SECTIONS}
    ran = [e for e in exps.values() if e is not None]
    lines = ["# Experiments: results against the paper", ""]
    if not ran:
        lines += [f"No experiment results under `{exp_root}` (run `dvc repro` or `python -m src.run_experiment`)."]
        write_text(out_md, "\n".join(lines) + "\n")
        return "\n".join(lines)
    lines += [*intro_section(ran), *paper_section(exps, load_timings(capture_summary, learning_dir)),
              *ours_section(exps), *goals_section(exps)]
    figures.mkdir(parents=True, exist_ok=True)
    for title, name, body in SECTIONS:
        lines += experiment_section(title, exps[name], body, figures, out_md.parent)
    text = "\n".join(lines).rstrip() + "\n"
    write_text(out_md, text)
    return text
