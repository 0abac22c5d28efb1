"""The training-seed spread of `ours`: its chain trained again with other seeds, each scored on the structural targets.

    python -m src.bench.seeds --from /work/rebuild --dir /work/seeds      # seeds 1 and 2 beside the build's own 0

`--from` is a finished rebuild of this code (`python -m src.bench pipeline --dir ...`): its structural results
are seed 0, and its DVC cache and lock serve every stage the seeds leave alone (captures, COCO sets), so those
are checked out, not run. Each further seed gets its own workspace under `--dir`, with the seeds of the module
segmenter, the actuator segmenter and the `ours` controller set to it (the data, its splits and the targets stay
as they are). DVC then retrains that chain, the mask set between and the reconstructor `ours` uses, and the
structural experiment runs with `ours` alone: about 100 min per seed on 2 CPU cores. reports/bench/seeds.json is
rewritten after each seed, and a seed already in it is not run again, so a stopped study goes on where it stopped.

The figure a lab wants is `spread`: per N, how far the N-module means of the seeds lie apart, beside the 95 %
interval over targets of one build. A difference between two variants smaller than the spread is not the method's.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import yaml

from src import workspace
from src.bench import BENCH_DIR, write_report

SEEDED_STAGES = ("module_segmenter", "actuator_segmenter", "controller_ours")  # the chain `ours` runs on
VARIANT = "ours"
# what `ours` loads besides the segmenters: its controller, and the reconstructor it fills a missing channel with
# (trained again on the seed's mask set, with its own seed as it is)
TRAINED = ("train@controller_ours", "train@reconstructor_ours")
REPORT = BENCH_DIR / "seeds.json"


def structural_means(metrics_path: Path, variant: str = VARIANT) -> dict:
    """Per N: the variant's mean final normalized MSE, its 95 % interval over targets, and the target count."""
    if not metrics_path.exists():
        raise SystemExit(f"seed study: {metrics_path} does not exist (is the structural experiment built there?)")
    results = json.loads(metrics_path.read_text())["results"]
    if variant not in results:
        raise SystemExit(f"seed study: {metrics_path} has no results for {variant!r} (it has {sorted(results)})")
    return {n: {"final_nmse_mean": r["final_nmse_mean"], "final_nmse_ci95": r["final_nmse_ci95"],
                "targets": r["targets"], "runs": r["runs"]} for n, r in sorted(results[variant].items())}


def spread(by_seed: dict[str, dict]) -> dict:
    """Per N over the seeds: the lowest and highest mean, their range, and the std (ddof 1); beside them the
    interval half-width over targets of each seed, at its widest."""
    out = {}
    for n in sorted({n for means in by_seed.values() for n in means}, key=int):
        means = [m[n]["final_nmse_mean"] for m in by_seed.values() if n in m]
        halves = [(m[n]["final_nmse_ci95"][1] - m[n]["final_nmse_ci95"][0]) / 2 for m in by_seed.values()
                  if n in m and m[n]["final_nmse_ci95"] is not None]
        out[n] = {"seeds": len(means), "min": round(min(means), 4), "max": round(max(means), 4),
                  "range": round(max(means) - min(means), 4),
                  "std": round(float(np.std(means, ddof=1)), 4) if len(means) > 1 else None,
                  "target_ci95_halfwidth_max": round(max(halves), 4) if halves else None}
    return out


def seeded_params(params: dict, seed: int) -> dict:
    for stage in SEEDED_STAGES:
        if "seed" not in params.get(stage, {}):
            raise SystemExit(f"seed study: params.yaml {stage}.seed does not exist")
        params[stage]["seed"] = seed
    params["evaluate"]["overrides"] = [*params["evaluate"].get("overrides", []), f"only_variants=[{VARIANT}]",
                                       "tracking=false"]
    return params


def run_seed(source: Path, ws: Path, profile: str, seed: int) -> dict:
    """Retrain the seeded chain in `ws` (the rest restored from `source`'s cache) and score it; returns its figures."""
    ws = workspace.prepare(ws, profile)
    params = seeded_params(yaml.safe_load((ws / "params.yaml").read_text()), seed)
    (ws / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    env = workspace.dvc_env()

    def dvc(*args: str) -> None:
        subprocess.run([sys.executable, "-m", "dvc", *args], cwd=ws, env=env, check=True)

    # the build's products as they are: its cache (hard links, no copies) and its lock, checked out for everything
    # the seeded stages need, so DVC reruns only what a seed changes (the captures resume, so DVC's run cache
    # would not restore them)
    dvc("config", "--local", "cache.dir", str(source / ".dvc" / "cache"))
    dvc("config", "--local", "cache.type", "hardlink,copy")
    shutil.copy2(source / "dvc.lock", ws / "dvc.lock")
    dvc("checkout", "--with-deps", "-q", *TRAINED)
    stages_s = workspace.repro(ws, list(TRAINED))
    t0 = time.monotonic()
    out = "reports/experiments/structural"
    subprocess.run([sys.executable, "-m", "src.stages.evaluate", "--exp", "structural", "--out", out], cwd=ws,
                   env=env, check=True)
    return {"workspace": str(ws), "structural": structural_means(ws / out / "metrics.json"),
            "stages_s": stages_s, "structural_s": round(time.monotonic() - t0, 1)}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--from", dest="source", required=True, help="a finished rebuild's workspace (seed 0)")
    ap.add_argument("--dir", required=True, help="where each further seed's workspace goes")
    ap.add_argument("--seeds", nargs="+", type=int, default=[1, 2], help="further seeds (default: 1 2)")
    ap.add_argument("--report", type=Path, default=REPORT, help="default: reports/bench/seeds.json")
    args = ap.parse_args(argv)
    source = Path(args.source).resolve()
    if not (source / "params.yaml").exists() or not (source / ".dvc" / "cache").is_dir():
        raise SystemExit(f"seed study: --from {source} is not a rebuilt workspace (no params.yaml or DVC cache)")
    profile = yaml.safe_load((source / "params.yaml").read_text()).get("profile", "default")
    if 0 in args.seeds:
        raise SystemExit("seed study: seed 0 is the --from build's own; name further seeds")
    old = json.loads(args.report.read_text()) if args.report.exists() else {}
    same = old.get("from") == str(source) and old.get("profile") == profile
    by_seed = dict(old.get("by_seed", {})) if same else {}
    by_seed["0"] = {"workspace": str(source),
                    "structural": structural_means(source / "reports/experiments/structural/metrics.json")}

    def record() -> None:
        write_report("seeds", {"profile": profile, "from": str(source), "variant": VARIANT,
                               "seeded_stages": list(SEEDED_STAGES), "by_seed": by_seed,
                               "spread": spread({s: r["structural"] for s, r in by_seed.items()})}, args.report)

    record()
    for seed in args.seeds:
        if str(seed) in by_seed:
            print(f"seed {seed}: in {args.report} already, not run again")
            continue
        by_seed[str(seed)] = run_seed(source, Path(args.dir).resolve() / f"seed_{seed}", profile, seed)
        record()


if __name__ == "__main__":
    main()
