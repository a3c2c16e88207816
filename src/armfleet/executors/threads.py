"""Chunks of one jitted program spread over this machine's cores by threads.

XLA's CPU backend runs a small vmapped program (an IK chunk) on about one core, and JAX releases the GIL while
it runs, so chunks dispatched from a few threads use every core (IK 1.62x on 2 cores; the planner's
straight-motion check spreads over both cores by itself, and gains 10-20% from the threads). A chunk's result is the
same program on the same inputs whichever thread runs it, so the output does not depend on the thread count
(bit for bit; tests/test_robots.py checks it for the IK and the straight-motion check).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import Any, TypeVar

T = TypeVar("T")


def cpu_threads() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def thread_map(fn: Callable[[T], Any], items: Iterable[T], *, threads: int | None = None) -> Iterator[Any]:
    """``fn(item)`` for every item, in order, on up to ``threads`` threads (None: :func:`cpu_threads`).
    With one thread (or one item) it runs in the calling thread."""
    items = list(items)
    threads = cpu_threads() if threads is None else threads
    if threads <= 1 or len(items) <= 1:
        yield from map(fn, items)
        return
    with ThreadPoolExecutor(min(threads, len(items)), thread_name_prefix="armfleet-chunk") as pool:
        yield from pool.map(fn, items)
