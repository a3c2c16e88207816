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
from armfleet.executors.base import WORKER_ENV, ExecutorConfig, first_line, raise_failures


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

    def __init__(self, cfg: ExecutorConfig):
        self.workers = cfg.workers or os.cpu_count() or 1

    def map(self, fn, args, *, describe=str):
        if not args:
            return
        try:
            pool = ProcessPoolExecutor(min(self.workers, len(args)), mp_context=multiprocessing.get_context("spawn"),
                                       initializer=_start_worker, initargs=(dict(WORKER_ENV),))
        except OSError as exc:  # no POSIX semaphores (a sandbox without /dev/shm), no processes left
            raise ConfigError(f"worker processes cannot start here ({exc}): rerun with --executor local") from exc
        failures = []
        try:
            pending = {pool.submit(fn, *a): i for i, a in enumerate(args)}
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for future in sorted(done, key=pending.get):
                    i = pending.pop(future)
                    try:
                        result = future.result()
                    except BrokenProcessPool:
                        failures.append(f"work unit {describe(i)} was lost (a worker process died)")
                        continue
                    except Exception as exc:  # noqa: BLE001  (reported by name below, as Ray's executor does)
                        failures.append(f"work unit {describe(i)} failed: {type(exc).__name__}: {first_line(exc)}")
                        continue
                    yield i, result
        finally:  # on an error in the caller too: nothing queued starts, the running units finish
            pool.shutdown(wait=True, cancel_futures=True)
        raise_failures(failures)
