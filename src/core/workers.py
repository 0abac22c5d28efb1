"""Independent work items over the machine's cores: worker processes, results back in the order given.

The pipeline's render-bound loops (a capture's samples) handle items that do not depend on each other.
`ordered_map` runs them in worker processes started with `spawn` (none inherits a GL context or a thread pool)
and yields each result in input order, so a stage writes what one process would write, byte for byte.
`PIPELINE_WORKERS=1` runs everything in this process; unset, there is one worker per core.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Iterable, Iterator
from typing import Any, TypeVar

ENV = "PIPELINE_WORKERS"
T, R = TypeVar("T"), TypeVar("R")


def worker_count(items: int | None = None) -> int:
    """Worker processes to use: `PIPELINE_WORKERS`, else one per core; at most `items` (at least 1)."""
    env = os.environ.get(ENV, "").strip()
    try:
        n = int(env) if env else (os.cpu_count() or 1)
    except ValueError:
        n = 0
    if n < 1:
        raise ValueError(f"{ENV}={env!r}: give a positive whole number of worker processes")
    return n if items is None else max(1, min(n, items))


def ordered_map(fn: Callable[[T], R], items: Iterable[T], workers: int,
                initializer: Callable[..., Any] | None = None, initargs: tuple = ()) -> Iterator[R]:
    """`fn` over `items` in `workers` processes (each set up once by `initializer(*initargs)`), results in order.

    `fn` and `initializer` must be module-level functions. One worker runs them here, set-up included.
    """
    items = list(items)
    if workers <= 1 or len(items) <= 1:
        if initializer is not None:
            initializer(*initargs)
        yield from map(fn, items)
        return
    with multiprocessing.get_context("spawn").Pool(workers, initializer, initargs) as pool:
        yield from pool.imap(fn, items)  # leaving early (an error, Ctrl-C) terminates the workers


def threads_per_worker(workers: int) -> int:
    """Torch threads for each of `workers` processes sharing the machine's cores."""
    return max(1, (os.cpu_count() or 1) // max(1, workers))
