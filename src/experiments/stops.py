"""What stops an experiment, and how a stop is recorded: the rig vented first, then metrics.json, then one line."""

from __future__ import annotations

import contextlib
import logging
import signal
import threading
from collections.abc import Callable, Iterator

from src.data.atomic import LoadError, first_line
from src.experiments.conditions import RigPool
from src.experiments.outputs import ExperimentOutputs
from src.experiments.plan import RunSpec
from src.rig.base import raise_on_sigterm

log = logging.getLogger("experiment")


class ExperimentError(RuntimeError):
    """The experiment finished but some runs failed (their errors are in metrics.json)."""


class Progress:
    """Where the experiment is, for the line and the record a stop leaves."""

    def __init__(self, planned: int) -> None:
        self.planned, self.where, self.run, self.index = planned, "starting", None, 0

    def at(self, where: str) -> None:
        self.where, self.run = where, None

    def running(self, spec: RunSpec, index: int) -> None:
        self.where, self.run, self.index = "running", spec, index


def cause(error: BaseException) -> str:
    """What stopped a run or the experiment, as metrics.json says it."""
    text = f"{type(error).__name__}: {error}" if str(error) else type(error).__name__
    if isinstance(error, SystemExit) and error.code == 128 + signal.SIGTERM:
        text += " (SIGTERM)"
    return text


def record_stop(error: BaseException, progress: Progress, pool: RigPool, outputs: ExperimentOutputs,
                 metrics_of: Callable[[list[dict]], dict], summaries: list[dict]) -> None:
    """Vent, then put the stop in metrics.json (the run under way among the failed ones) and say it in one line."""
    pool.close()  # vents and closes; a run under way has vented already
    stopped = None
    if progress.run is not None:
        with contextlib.suppress(LoadError):
            stopped = outputs.read_run_summary(progress.run.run_id)
    step = stopped.get("interrupted_at_step") if stopped else None
    metrics = metrics_of(summaries + ([stopped] if stopped else []))
    metrics["interrupted"] = {"error": cause(error), "during": progress.where,
                              "run": progress.run.run_id if progress.run else None, "step": step}
    saved = f"results so far in {outputs.root}/"
    try:
        outputs.write_metrics(metrics)
    except OSError as e:  # the stop itself may be a full disk; the line still has to come
        saved = f"metrics.json not written ({e})"
    at = f"at step {step} of run {progress.run.run_id} [{progress.index}/{progress.planned}]" \
        if progress.run is not None else f"while {progress.where}"
    if isinstance(error, KeyboardInterrupt | SystemExit):
        log.warning("interrupted %s: rig vented, %s", at, saved)
    else:
        log.error("stopped %s (%s): rig vented, %s", at, first_line(error), saved)


@contextlib.contextmanager
def recording_stops(progress: Progress, pool: RigPool, outputs: ExperimentOutputs,
                     metrics_of: Callable[[list[dict]], dict], summaries: list[dict]) -> Iterator[None]:
    """Whatever stops the experiment inside: vent, record it (`_record_stop`), let it go on."""
    try:
        yield
    except BaseException as e:
        record_stop(e, progress, pool, outputs, metrics_of, summaries)
        raise


# --- the command line ----------------------------------------------------------------------------
EXIT_FAILED_RUNS, EXIT_REFUSED, EXIT_SIGINT = 1, 2, 130  # SIGTERM: 143, from SystemExit(128 + 15)


def run_cli(main: Callable[..., object], *args: object, **kwargs: object) -> int:
    """`main(*args, **kwargs)` as a command: its exit status, and one line instead of a traceback for what a lab can
    act on. Runs that failed: 1 (metrics.json lists them). A refused value, folder or file, or a write that failed:
    2, the line naming it. Ctrl-C: 130, SIGTERM: 143, after the runner's line saying where it stopped (both stop
    the run even where the shell that started it ignores SIGINT, as in a background job)."""
    previous = {}
    if threading.current_thread() is threading.main_thread():
        previous = {signal.SIGINT: signal.signal(signal.SIGINT, signal.default_int_handler),
                    signal.SIGTERM: signal.signal(signal.SIGTERM, raise_on_sigterm)}
    try:
        main(*args, **kwargs)
        return 0
    except ExperimentError as e:
        log.error("%s", e)
        return EXIT_FAILED_RUNS
    except KeyboardInterrupt:
        return EXIT_SIGINT
    except (ValueError, OSError) as e:  # the messages name the key, folder or file
        log.debug("refused", exc_info=True)
        log.error("%s", " ".join(line.strip() for line in str(e).splitlines() if line.strip()) or first_line(e))
        return EXIT_REFUSED
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
