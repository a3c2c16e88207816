"""The executor seam: one protocol, a local implementation, and the factory that picks one."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator, Sequence
from typing import Any, Protocol

from armfleet.errors import ConfigError, ExecutorError


#: environment of every worker process (``processes`` and Ray workers): one thread each for XLA, Eigen and BLAS,
#: JAX on the CPU. XLA's flags are part of JAX's compilation-cache key; the `armfleet` command runs with the same
#: XLA flags (``armfleet.cli.main.use_one_thread_xla``), so it and its workers share compiled programs. The flags
#: do not change results (tested).
WORKER_ENV = {
    "JAX_PLATFORMS": "cpu",
    "XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1",
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "PYTHONWARNINGS": "ignore",
}


@dataclasses.dataclass(frozen=True)
class ExecutorConfig:
    """Which executor runs the work units.

    name: ``local`` (this process, one unit after another), ``processes`` (worker processes of this machine) or
    ``ray``; address: an existing Ray cluster (``auto`` or ``HOST:PORT``; None starts a local one); workers: the
    worker processes, or the CPUs of a local Ray cluster (None: one per core); retries: how often Ray reruns a unit
    whose worker died (a unit that raises is not rerun: it is reported).
    """

    name: str = "local"
    address: str | None = None
    workers: int | None = None
    retries: int = 2

    def __post_init__(self):
        if self.name not in FACTORIES:
            raise ConfigError(f"--executor {self.name!r} is not one of {', '.join(FACTORIES)}")
        if self.workers is not None and (isinstance(self.workers, bool) or self.workers < 1):
            raise ConfigError(f"--workers {self.workers} must be at least 1")
        if self.retries < 0:
            raise ConfigError(f"retries {self.retries} must be at least 0")
        if self.workers is not None and self.name == "local":
            raise ConfigError(f"--workers {self.workers} needs --executor processes or ray (local runs every unit in "
                              "this process)")
        if self.address is not None and self.name != "ray":
            raise ConfigError(f"--address {self.address!r} needs --executor ray")


class Schedule:
    """The order in which the units of one ``map`` start, one at a time as workers free up.

    ``after[i]``: another unit that unit i waits for, until it has ended (finished or failed; None: no wait; no unit
    may wait, through others, for itself): a unit that reuses another's output (blr's evaluation, ours' training)
    starts as soon as that one is done, without a barrier between the two kinds. ``group[i]``: the unit's compiled
    programs (a method and scenario): while a group has a unit running and none finished, another worker takes the
    next unit of another group if one can start, because two workers that start one group together compile the same
    programs twice, where the second to start later loads them from the persistent compilation cache. Otherwise the
    first unit in order that can start is taken. Which worker runs a unit changes no result (units are pure
    functions of their arguments), only the wall time."""

    def __init__(self, n: int, after: Sequence[int | None] | None = None, group: Sequence[Any] | None = None):
        self.after = list(after) if after is not None else [None] * n
        self.group = list(group) if group is not None else list(range(n))
        if len(self.after) != n or len(self.group) != n:
            raise ConfigError(f"a schedule of {n} units needs {n} dependencies and {n} groups")
        for i, a in enumerate(self.after):
            if a is not None and not (0 <= a < n and a != i):
                raise ConfigError(f"unit {i} waits for unit {a}: not another unit of the {n}")
        for i in range(n):  # a chain of waits that comes back to i would never start
            j, seen = self.after[i], 0
            while j is not None and seen < n:
                if j == i:
                    raise ConfigError(f"unit {i} waits for itself through other units: no unit of the chain can start")
                j, seen = self.after[j], seen + 1
        self.waiting, self.running, self.ended, self.warm = list(range(n)), set(), set(), set()

    def next(self) -> int | None:
        """The unit to start now (marked running), or None where none can start until a running one ends."""
        ready = [i for i in self.waiting if self.after[i] is None or self.after[i] in self.ended]
        if not ready:
            return None
        cold = {self.group[j] for j in self.running} - self.warm
        pick = next((i for i in ready if self.group[i] not in cold), ready[0])
        self.waiting.remove(pick)
        self.running.add(pick)
        return pick

    def end(self, i: int, ok: bool = True) -> None:
        """Unit i has ended: finished (``ok``: its group's programs are compiled) or failed."""
        self.running.discard(i)
        self.ended.add(i)
        if ok:
            self.warm.add(self.group[i])


class Executor(Protocol):
    name: str
    #: every unit runs on this machine, whose cores this process's jitted chunks already use (``thread_map``)
    this_machine: bool

    def map(self, fn: Callable[..., Any], args: Sequence[tuple], *, describe: Callable[[int], str] = str,
            after: Sequence[int | None] | None = None,
            group: Sequence[Any] | None = None) -> Iterator[tuple[int, Any]]:
        """Run ``fn(*args[i])`` for every i, started in the order of :class:`Schedule` (``after``, ``group``);
        yield ``(i, result)`` as units finish. A unit that fails raises :class:`ExecutorError` naming
        ``describe(i)`` once the units already running have finished."""
        ...


class LocalExecutor:
    """Every unit in this process, one after another in the schedule's order (the given order where no unit
    waits for a later one)."""

    name = "local"
    this_machine = True

    def map(self, fn, args, *, describe=str, after=None, group=None):
        schedule = Schedule(len(args), after, group)
        while (i := schedule.next()) is not None:
            try:
                result = fn(*args[i])
            except ExecutorError:
                raise
            except Exception as exc:
                from armfleet.errors import ArmfleetError

                if isinstance(exc, ArmfleetError):
                    raise
                raise ExecutorError(f"work unit {describe(i)} failed: {type(exc).__name__}: {exc}") from exc
            schedule.end(i)
            yield i, result


def _processes(cfg: ExecutorConfig) -> Executor:
    from armfleet.executors.processes import ProcessExecutor

    return ProcessExecutor(cfg)


def _ray(cfg: ExecutorConfig) -> Executor:
    from armfleet.executors.ray import RayExecutor

    return RayExecutor(cfg)


#: the factory of each executor (imported when chosen: Ray is an optional extra)
FACTORIES: dict[str, Callable[[ExecutorConfig], Executor]] = {
    "local": lambda cfg: LocalExecutor(), "processes": _processes, "ray": _ray}


def make_executor(cfg: ExecutorConfig = ExecutorConfig()) -> Executor:
    """The executor of ``cfg``. For Ray this connects to (or starts) the cluster at once, before this process
    runs any JAX computation."""
    return FACTORIES[cfg.name](cfg)


def first_line(exc: BaseException) -> str:
    """The first line of an exception's message (a unit's failure is reported in one line)."""
    text = str(exc).strip().splitlines()
    return text[0] if text else ""


def raise_failures(failures: list[str]) -> None:
    """After a multi-worker ``map``: the units that failed (one line each), as one :class:`ExecutorError` naming
    the first and counting the rest; nothing if none failed."""
    if failures:
        more = f" (and {len(failures) - 1} more)" if len(failures) > 1 else ""
        raise ExecutorError(f"{failures[0]}{more}; what finished is kept: rerun the command to resume")


#: the executors' names
EXECUTORS = tuple(FACTORIES)
