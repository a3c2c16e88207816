"""Where work units run: in this process (``local``), in worker processes of this machine (``processes``), or as
Ray tasks (``ray``).

An executor maps a module-level function over a list of argument tuples and yields ``(index, result)`` as the
units finish. Units write their large outputs themselves (shards, checkpoints) and return small summaries, so
the driver's memory does not grow with the size of the work. Each unit must be a pure function of its arguments
(its randomness from keys it derives itself), so the outputs do not depend on the executor or the number of
workers.
"""

from armfleet.executors.base import EXECUTORS, WORKER_ENV, Executor, ExecutorConfig, LocalExecutor, make_executor
from armfleet.executors.processes import ProcessExecutor

__all__ = ["EXECUTORS", "WORKER_ENV", "Executor", "ExecutorConfig", "LocalExecutor", "ProcessExecutor", "make_executor"]
