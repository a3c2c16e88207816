"""What JAX's persistent compilation cache costs per write with its size limit on and off.

With ``JAX_COMPILATION_CACHE_MAX_SIZE`` > 0, each write (each compiled program) first reads the size and the
access-time file of every entry in the cache (``jax._src.lru_cache.LRUCache._evict_if_needed``), under a file lock
that the processes sharing the cache wait on; so the writes into a cache of n entries cost O(n) each. With -1 (what
armfleet's commands use since they cut the cache once per command themselves, ``armfleet.cli.main.trim_cache``)
a write is a file. Writes ``--entries`` entries of ``--size`` bytes into an empty cache each way, in this process,
and prints the CPU of each, the mean CPU per write over the last 100, and the cost of one trim_cache pass over the
filled cache.

Usage: python benchmarks/xla_cache.py [--entries 2500] [--size 20000]
"""

import argparse
import os
import tempfile
import time
from pathlib import Path

from jax._src.lru_cache import LRUCache

from armfleet.cli.main import trim_cache


def fill(path: Path, max_size: int, entries: int, value: bytes) -> tuple[float, float]:
    """CPU seconds of ``entries`` writes, and the mean of the last 100."""
    cache, last = LRUCache(str(path), max_size=max_size), []
    start = time.process_time()
    for i in range(entries):
        t = time.process_time()
        cache.put(f"entry{i:06d}", value)
        last = (last + [time.process_time() - t])[-100:]
    return time.process_time() - start, sum(last) / len(last)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--entries", type=int, default=2500)
    parser.add_argument("--size", type=int, default=20000, help="bytes an entry (the suite's median is of this order)")
    args = parser.parse_args()
    value = os.urandom(args.size)
    with tempfile.TemporaryDirectory() as bounded, tempfile.TemporaryDirectory() as unbounded:
        on, on_last = fill(Path(bounded), 1 << 30, args.entries, value)
        off, off_last = fill(Path(unbounded), -1, args.entries, value)
        t = time.process_time()
        removed = trim_cache(Path(unbounded), 1 << 30)
        trim = time.process_time() - t
    print(f"{args.entries} writes of {args.size} bytes: JAX's limit on {on:.2f} s CPU ({on_last * 1e3:.2f} ms a write "
          f"over the last 100), off {off:.2f} s ({off_last * 1e3:.3f} ms): {on / off:.0f}x; one trim_cache pass over "
          f"the {args.entries} entries {trim * 1e3:.1f} ms ({removed} removed: under the 1 GiB limit)")


if __name__ == "__main__":
    main()
