"""Run the DVC pipeline on the smoke profile in a scratch workspace (tiny sizes, same code paths).

    python -m src.smoke --dir .smoke      # what `make smoke` runs; the e2e test runs it too

The workspace (src/workspace.py) gets a copy of dvc.yaml, conf/ and src/, and a params.yaml that is the project's
with params.smoke.yaml merged over it (`profile: smoke`), so the project's own data/ and models/ are never
touched and DVC tracks the values that run. Each stage's seconds go to <dir>/stage_seconds.json.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from src import workspace


def run(directory: str | Path, targets: list[str] | tuple[str, ...] = ()) -> Path:
    ws = workspace.prepare(directory, "smoke")
    seconds = workspace.repro(ws, targets)
    (ws / "stage_seconds.json").write_text(json.dumps(seconds, indent=2) + "\n")
    return ws


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dir", default=".smoke", help="scratch workspace (default: .smoke)")
    ap.add_argument("targets", nargs="*", help="stages to reproduce (default: all)")
    args = ap.parse_args(argv)
    print(f"smoke pipeline in {run(args.dir, args.targets)}")


if __name__ == "__main__":
    main()
