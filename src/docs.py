"""Figures in the README and docs come from `reports/`, so none can go stale.

Two mechanisms, both checked by `tests/test_docs.py`:

- The README's headline table is written from the experiments' `metrics.json` between the markers
  `<!-- headline:begin -->` and `<!-- headline:end -->` (`python -m src.docs --write`).
- Any other figure a doc quotes from a report is a *citation*: the number, an optional unit, then a link to
  the report whose title is the figure's key path, e.g.
  `0.973 [↗](reports/segmenters/metrics.json "module.segm_AP")`. A key path may end in `*100` (a fraction
  quoted in %) or `/60` (seconds quoted in minutes). The number must equal the report's value rounded to the
  number of decimals it is written with.

    python -m src.docs --check     # exit 1 and list every stale figure
    python -m src.docs --write     # rewrite the README's headline block from reports/
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
from dataclasses import dataclass
from pathlib import Path

from src.config import ROOT

DOCS = ("README.md", "docs/decisions.md", "docs/experiments.md", "docs/hardware.md")
BEGIN, END = "<!-- headline:begin -->", "<!-- headline:end -->"

# (label, experiment, variant): one row per controller, each from the experiment that runs it on all N.
HEADLINE_ROWS = (
    ("`ours`", "structural", "ours"),
    ("`ours_2view`", "structural", "ours_2view"),
    ("`ours_backtrack`", "structural", "ours_backtrack"),
    ("`paper`", "structural", "paper"),
    ("`paper_noaug`", "ablation", "paper_noaug"),
    ("IBVS + Broyden baseline", "baseline", "ibvs_broyden"),
)

# A citation may wrap across lines wherever it has a space.
CITATION = re.compile(r"(?P<num>-?\d+(?:\.\d+)?)(?P<unit>\s?(?:mm|ms|min|s|V|%|×))?"
                      r"\s+\[↗\]\((?P<path>[^\s)]+)\s+\"(?P<key>[^\"]+)\"\)")
MARK = "[↗]"


def _metrics(reports: Path, experiment: str) -> dict:
    path = reports / "experiments" / experiment / "metrics.json"
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise SystemExit(f"{path}: cannot read the experiment's metrics ({e})") from e


def headline_table(reports: Path) -> str:
    """The README's results table: final normalized MSE by N, the noise floor, and the N = 5 tip error."""
    metrics = {experiment: _metrics(reports, experiment) for _, experiment, _ in HEADLINE_ROWS}  # each read once
    structural = metrics["structural"]
    counts = [str(n) for n in structural["module_counts"]]
    def planned(experiment: str, n: str) -> int:  # targets at N, whether or not their runs finished
        m = metrics[experiment]
        return int(m.get("targets_by_n", {}).get(n, len(m["postures"])))

    lines = ["| final normalized MSE, mean over targets | " + " | ".join(f"N = {n}" for n in counts)
             + " | N = 5 tip error (depth part) |",
             "|---" * (len(counts) + 2) + "|"]
    for label, experiment, variant in HEADLINE_ROWS:
        results = metrics[experiment]["results"][variant]
        cells = []
        for n in counts:
            r = results.get(n)
            if r is None or r["final_nmse_mean"] is None:
                cells.append("–")
                continue
            short = "" if r["runs"] == planned(experiment, n) else f" ({r['runs']} of {planned(experiment, n)})"
            cells.append(f"{r['final_nmse_mean']:.3f}{short}")
        tip = results.get(counts[-1])
        cells.append("–" if tip is None or tip["final_tip_error_mm_mean"] is None else
                     f"{tip['final_tip_error_mm_mean']:.0f} mm ({tip['final_tip_error_depth_mm_mean']:.0f})")
        fewer = planned(experiment, counts[0]) != planned("structural", counts[0])  # fewer targets: say so
        lines.append(f"| {label}{f' ({planned(experiment, counts[0])} targets per N)' if fewer else ''} | "
                     + " | ".join(cells) + " |")
    floor = structural["results"]["ours"]
    lines.append("| noise floor (two captures of the target) | "
                 + " | ".join(f"{floor[n]['noise_floor_nmse_mean']:.3f}" for n in counts) + " | – |")
    return "\n".join(lines)


def write_headline(readme: Path, reports: Path) -> bool:
    """Rewrite the block between the markers; True when the README changed."""
    text = readme.read_text()
    new = _replace_block(text, headline_table(reports), readme)
    if new != text:
        readme.write_text(new)
    return new != text


def _replace_block(text: str, block: str, where: Path) -> str:
    if BEGIN not in text or END not in text:
        raise SystemExit(f"{where}: the markers {BEGIN} and {END} are missing")
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    return f"{head}{BEGIN}\n{block}\n{END}{tail}"


@dataclass(frozen=True)
class Citation:
    doc: Path
    line: int
    quoted: str
    report: Path
    key: str


def citations(doc: Path) -> list[Citation]:
    """Every citation of a doc; a `[↗]` that is not part of one is an error naming its line."""
    text = doc.read_text()
    out = [Citation(doc, text.count("\n", 0, m.start("path")) + 1, m["num"],
                    Path(os.path.normpath(doc.parent / m["path"])), m["key"]) for m in CITATION.finditer(text)]
    if len(out) != text.count(MARK):
        cited = {c.line for c in out}
        bad = [i for i, line in enumerate(text.splitlines(), 1) if MARK in line and i not in cited]
        raise ValueError(f"{doc}: a {MARK} that is not a citation (number, link, key title) near line "
                         f"{bad[0] if bad else '?'}")
    return out


def cited_value(report: Path, key: str) -> float:
    """The value at a key path (`a.b.0.c`, optionally `*100` or `/60`) of a JSON report."""
    scale = 1.0
    if key.endswith("*100"):
        key, scale = key[:-4], 100.0
    elif key.endswith("/60"):
        key, scale = key[:-3], 1 / 60
    value = json.loads(report.read_text())
    for part in key.split("."):
        value = value[int(part)] if isinstance(value, list) else value[part]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{key} is {value!r}, not a number")
    return float(value) * scale


def stale_figures(root: Path = ROOT, docs: tuple[str, ...] = DOCS) -> list[str]:
    """Every figure in the docs that differs from its report, one line each (empty when all hold)."""
    problems = []
    readme = root / "README.md"
    text = readme.read_text()
    if _replace_block(text, headline_table(root / "reports"), readme) != text:
        problems.append(f"{readme}: the headline table differs from reports/ (python -m src.docs --write)")
    for name in docs:
        try:
            cited = citations(root / name)
        except ValueError as e:
            problems.append(str(e))
            continue
        for c in cited:
            where = f"{c.doc.relative_to(root)}:{c.line}"
            try:
                value = cited_value(c.report, c.key)
            except (OSError, json.JSONDecodeError, KeyError, IndexError, ValueError) as e:
                problems.append(f"{where}: {c.key} in {c.report}: {e!r}")
                continue
            decimals = len(c.quoted.split(".")[1]) if "." in c.quoted else 0
            if abs(value - float(c.quoted)) > 0.5 * 10 ** -decimals + 1e-9:  # the quote rounds the value
                problems.append(f"{where}: quotes {c.quoted}, {c.report.relative_to(root)} {c.key} is "
                                f"{round(value, decimals)}")
    return problems


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--write", action="store_true", help="rewrite the README's headline block first")
    ap.add_argument("--check", action="store_true", help="exit 1 when any figure is stale")
    args = ap.parse_args(argv)
    if args.write and write_headline(ROOT / "README.md", ROOT / "reports"):
        print("README.md: headline table rewritten from reports/")
    problems = stale_figures()
    for p in problems:
        print(p)
    if not problems:
        print(f"every figure in {', '.join(DOCS)} matches reports/")
    sys.exit(1 if problems and args.check else 0)


if __name__ == "__main__":
    main()
