"""Run the DVC pipeline on the smoke profile in a scratch workspace (tiny sizes, same code paths).

    python -m src.smoke --dir .smoke      # what `make smoke` runs; the e2e test runs it too

The workspace gets a copy of dvc.yaml, conf/ and src/, and a params.yaml that is the project's with
params.smoke.yaml merged over it (`profile: smoke`), so the project's own data/ and models/ are never
touched and DVC tracks the values that run.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
from pathlib import Path

import yaml

from src.config import ROOT, with_profile


def prepare(workspace: str | Path) -> Path:
    ws = Path(workspace).resolve()
    ws.mkdir(parents=True, exist_ok=True)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for name in ("src", "conf"):
        shutil.rmtree(ws / name, ignore_errors=True)
        shutil.copytree(ROOT / name, ws / name, ignore=ignore)
    shutil.copy2(ROOT / "dvc.yaml", ws / "dvc.yaml")
    params = with_profile(yaml.safe_load((ROOT / "params.yaml").read_text()),
                          yaml.safe_load((ROOT / "params.smoke.yaml").read_text()), "smoke")
    (ws / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    if not (ws / ".dvc").exists():
        subprocess.run([sys.executable, "-m", "dvc", "init", "--no-scm", "-q"], cwd=ws, check=True)
    return ws


def run(workspace: str | Path, targets: list[str] = ()) -> Path:
    ws = prepare(workspace)
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"}
    subprocess.run([sys.executable, "-m", "dvc", "repro", *targets], cwd=ws, env=env, check=True)
    return ws


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dir", default=".smoke", help="scratch workspace (default: .smoke)")
    ap.add_argument("targets", nargs="*", help="stages to reproduce (default: all)")
    args = ap.parse_args(argv)
    print(f"smoke pipeline in {run(args.dir, args.targets)}")


if __name__ == "__main__":
    main()
