"""Work units as Ray tasks (the optional ``ray`` extra).

Each task takes one CPU; its worker is started with one XLA/BLAS thread (``WORKER_ENV``), so N workers use N
cores instead of oversubscribing them. A task whose worker dies (killed, out of memory) is rerun by Ray up to
``retries`` times; a task that raises is not rerun (the same inputs would raise again): the error is reported
with the unit's name after the other running units finish, and, because units write their outputs atomically and
skip what exists, a rerun of the command resumes.
"""

from __future__ import annotations

import os

from armfleet.errors import ConfigError
from armfleet.executors.base import WORKER_ENV, ExecutorConfig, Schedule, first_line, raise_failures


def _ray():
    try:
        import ray
    except ImportError as exc:
        raise ConfigError("--executor ray needs Ray: pip install 'armfleet[ray]' (or pip install ray)") from exc
    return ray


class RayExecutor:
    name = "ray"

    def __init__(self, cfg: ExecutorConfig):
        ray = _ray()
        self.cfg = cfg
        self.this_machine = cfg.address is None  # a local cluster of --workers CPUs
        if not ray.is_initialized():
            kwargs = {"runtime_env": {"env_vars": WORKER_ENV}, "log_to_driver": False,
                      "include_dashboard": False, "configure_logging": False}
            if cfg.address is None:
                kwargs["num_cpus"] = cfg.workers or os.cpu_count()
            try:
                ray.init(address=cfg.address, **kwargs)
            except (ConnectionError, RuntimeError, ValueError) as exc:
                raise ConfigError(f"could not reach the Ray cluster at --address {cfg.address!r} ({exc}): start one "
                                  "with `ray start --head`, or leave --address out for a local one") from exc

    def map(self, fn, args, *, describe=str, after=None, group=None):
        ray = _ray()
        remote = ray.remote(num_cpus=1, max_retries=self.cfg.retries, retry_exceptions=False)(fn)
        schedule = Schedule(len(args), after, group)
        slots = max(1, int(ray.cluster_resources().get("CPU", 1)))  # one task per CPU of the cluster in flight
        pending, failures = {}, []

        def start():
            while len(pending) < slots and (i := schedule.next()) is not None:
                pending[remote.remote(*args[i])] = i

        start()
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            ref = done[0]
            i = pending.pop(ref)
            try:
                result = ray.get(ref)
            except ray.exceptions.RayTaskError as exc:
                cause = exc.cause if getattr(exc, "cause", None) is not None else exc
                failures.append(f"work unit {describe(i)} failed: {type(cause).__name__}: {first_line(cause)}")
                schedule.end(i, ok=False)
                start()
                continue
            except (ray.exceptions.WorkerCrashedError, ray.exceptions.NodeDiedError,
                    ray.exceptions.RayError) as exc:
                failures.append(f"work unit {describe(i)} was lost (its worker died {self.cfg.retries + 1} times: "
                                f"{type(exc).__name__})")
                schedule.end(i, ok=False)
                start()
                continue
            schedule.end(i)
            start()
            yield i, result
        raise_failures(failures)

