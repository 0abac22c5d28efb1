"""python -m src.bench [topic ...]: run the benchmarks (all by default)."""

from __future__ import annotations

import argparse
import importlib

TOPICS = ["capture", "perception", "control_step"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("topics", nargs="*", choices=TOPICS, default=TOPICS)
    for topic in ap.parse_args().topics:
        importlib.import_module(f"src.bench.{topic}").main()


if __name__ == "__main__":
    main()
