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
S, T, R = TypeVar("S"), TypeVar("T"), TypeVar("R")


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


def ordered_map(fn: Callable[[S, T], R], items: Iterable[T], workers: int, setup: Callable[..., S],
                *setup_args: Any) -> Iterator[R]:
    """`fn(state, item)` for each of `items`, in `workers` processes, results in order. Each process makes its
    `state = setup(*setup_args)` once (a rig, loaded models); one worker makes it here and keeps it here.

    `fn` and `setup` must be module-level functions, and `setup_args` picklable, when `workers` > 1.
    """
    items = list(items)
    if workers <= 1 or len(items) <= 1:
        state = setup(*setup_args)
        yield from (fn(state, item) for item in items)
        return
    with multiprocessing.get_context("spawn").Pool(workers, _set_up, (fn, setup, setup_args)) as pool:
        yield from pool.imap(_run, items)  # leaving early (an error, Ctrl-C) terminates the workers


_PROCESS: dict = {}  # in a worker process: its fn and the state its setup made


def _set_up(fn: Callable, setup: Callable, setup_args: tuple) -> None:
    _PROCESS.update(fn=fn, state=setup(*setup_args))


def _run(item: Any) -> Any:
    return _PROCESS["fn"](_PROCESS["state"], item)


def threads_per_worker(workers: int) -> int:
    """Torch threads for each of `workers` processes sharing the machine's cores."""
    return max(1, (os.cpu_count() or 1) // max(1, workers))
