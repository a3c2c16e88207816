"""Work units in worker processes of this machine (``processes``): the standard library's process pool, no extra.

Each worker is a fresh interpreter (``spawn``, so it never inherits a forked JAX runtime) started with the same
one-thread environment as a Ray worker (``WORKER_ENV``), so N workers use N cores without oversubscribing them,
and it dies with the command (``PR_SET_PDEATHSIG`` on Linux): a killed run leaves no worker behind to finish its
units. Failures are reported as Ray's are: a unit that raises is named after the running units finish; a unit
whose worker died is reported as lost (no retry: the pool cannot restart one worker); what finished is kept, and a
rerun of the command resumes.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool

from armfleet.errors import ConfigError
from armfleet.executors.base import WORKER_ENV, ExecutorConfig, Schedule, first_line, raise_failures


def _start_worker(env: dict[str, str]) -> None:
    """Runs first in every worker, before any JAX computation (XLA reads its flags when its client starts). The
    persistent compilation cache's settings need nothing here: they come with the driver's environment."""
    os.environ.update(env)
    try:  # Linux: die with the parent, so a SIGKILLed command leaves no worker running
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


class ProcessExecutor:
    """``workers`` worker processes (None: one per core), started for each ``map`` and closed after it."""

    name = "processes"
    this_machine = True

    def __init__(self, cfg: ExecutorConfig):
        self.workers = cfg.workers or os.cpu_count() or 1

    def map(self, fn, args, *, describe=str, after=None, group=None):
        if not args:
            return
        schedule = Schedule(len(args), after, group)
        slots = min(self.workers, len(args))
        try:
            pool = ProcessPoolExecutor(slots, mp_context=multiprocessing.get_context("spawn"),
                                       initializer=_start_worker, initargs=(dict(WORKER_ENV),))
        except OSError as exc:  # no POSIX semaphores (a sandbox without /dev/shm), no processes left
            raise ConfigError(f"worker processes cannot start here ({exc}): rerun with --executor local") from exc
        failures, pending = [], {}

        def start():  # one unit per free worker, in the schedule's order (none queued behind the workers)
            while len(pending) < slots and (i := schedule.next()) is not None:
                try:
                    pending[pool.submit(fn, *args[i])] = i
                except BrokenProcessPool:  # a worker died earlier: nothing more can start
                    failures.append(f"work unit {describe(i)} was lost (a worker process died)")
                    schedule.end(i, ok=False)

        try:
            start()
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for future in sorted(done, key=pending.get):
                    i = pending.pop(future)
                    try:
                        result = future.result()
                    except BrokenProcessPool:
                        failures.append(f"work unit {describe(i)} was lost (a worker process died)")
                        schedule.end(i, ok=False)
                        continue
                    except Exception as exc:  # noqa: BLE001  (reported by name below, as Ray's executor does)
                        failures.append(f"work unit {describe(i)} failed: {type(exc).__name__}: {first_line(exc)}")
                        schedule.end(i, ok=False)
                        continue
                    schedule.end(i)
                    start()  # the next unit runs while the caller takes this one's result
                    yield i, result
                start()
        finally:  # on an error in the caller too: nothing queued starts, the running units finish
            pool.shutdown(wait=True, cancel_futures=True)
        raise_failures(failures)
