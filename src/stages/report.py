"""Stage `report`: reports/summary.md, every experiment beside the paper's figures, with plots.

Then MLflow: each experiment's parent run gets that experiment's figures and final tables (a tracking
failure only warns; the report is written first).

    python -m src.stages.report [--experiments reports/experiments] [--out reports/summary.md]
        [--figures reports/figures] [--capture data/capture/summary.json] [--learning reports/learning]
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from src.experiments.summary import build_summary
from src.tracking import log_report

log = logging.getLogger("report")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--experiments", default="reports/experiments")
    ap.add_argument("--out", default="reports/summary.md")
    ap.add_argument("--figures", default="reports/figures")
    ap.add_argument("--capture", default="data/capture/summary.json", help="capture timings (optional)")
    ap.add_argument("--learning", default="reports/learning", help="training reports with train_s (optional)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    markdown = build_summary(Path(args.experiments), Path(args.out), Path(args.figures), Path(args.capture),
                             Path(args.learning))
    log.info("wrote %s", args.out)
    log_report(Path(args.experiments), markdown, Path(args.out), Path(args.figures))


if __name__ == "__main__":
    main()
