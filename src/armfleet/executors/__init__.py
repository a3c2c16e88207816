"""Where work units run: in this process (``local``, the default) or as Ray tasks (``ray``).

An executor maps a module-level function over a list of argument tuples and yields ``(index, result)`` as the
units finish. Units write their large outputs themselves (shards, checkpoints) and return small summaries, so
the driver's memory does not grow with the size of the work. Each unit must be a pure function of its arguments
(its randomness from keys it derives itself), so the outputs do not depend on the executor or the number of
workers.
"""

from armfleet.executors.base import EXECUTORS, Executor, ExecutorConfig, LocalExecutor, make_executor

__all__ = ["EXECUTORS", "Executor", "ExecutorConfig", "LocalExecutor", "make_executor"]
