"""Shared CLI plumbing: stderr console for logs and progress, stdout for results."""

from __future__ import annotations

import shlex
import sys
from contextlib import contextmanager

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

#: results on stdout, never wrapped (scripts read these lines); logs and progress on stderr
out = Console(soft_wrap=True, highlight=False, width=None if sys.stdout.isatty() else 200)
err = Console(stderr=True, soft_wrap=True, highlight=False)


#: the command line being run (set by :func:`armfleet.cli.main.main`), recorded in what it writes
COMMAND_LINE = ["armfleet"]


def command_line() -> str:
    return shlex.join(COMMAND_LINE)


@contextmanager
def progress_bar():
    """A rich progress bar on stderr; yields ``update(stage, done, total, label=None)`` (label: the text shown,
    default the stage)."""
    columns = (TextColumn("{task.description:<22}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
               TimeElapsedColumn(), TimeRemainingColumn())
    with Progress(*columns, console=err, transient=False) as bar:
        tasks: dict[str, int] = {}

        def update(stage: str, done: int, total: int, label: str | None = None) -> None:
            if stage not in tasks:
                tasks[stage] = bar.add_task(label or stage, total=total)
            bar.update(tasks[stage], completed=done, total=total, description=label or stage)

        yield update


def executor_config(name: str, address: str | None, workers: int | None):
    """The executor options of a command (``--executor --address --workers``) as an :class:`ExecutorConfig`."""
    from armfleet.executors import ExecutorConfig

    return ExecutorConfig(name=name, address=address, workers=workers)
