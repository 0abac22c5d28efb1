"""python -m src.bench [topic ...]: run the benchmarks (all but the bare rebuild, `pipeline`, by default)."""

from __future__ import annotations

import argparse
import importlib

TOPICS = ["capture", "perception", "control_step", "training"]
LONG_TOPICS = ["pipeline"]  # hours on a CPU: named, never by default


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("topics", nargs="*", choices=TOPICS + LONG_TOPICS, default=TOPICS)
    for topic in ap.parse_args().topics:
        module = importlib.import_module(f"src.bench.{topic}")
        module.main([]) if topic in LONG_TOPICS else module.main()


if __name__ == "__main__":
    main()
