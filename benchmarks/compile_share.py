"""How much of a small cold `reproduce` run is XLA compiling: total seconds, compilations, and the programs that
take longest to compile.

The run is test_reproduce's tiny one (22 robots per platform, 24 targets, 2 epochs, one novel robot per
platform, the ours-paper ablation row) in this process (the local executor), with an empty compilation cache
and the worker processes' one-thread XLA flags, so every program is compiled once. ``--small`` runs scenario (b)
with ours alone.

Usage: python benchmarks/compile_share.py [--small]
"""

import argparse
import collections
import dataclasses
import logging
import os
import re
import sys
import tempfile
import time
from pathlib import Path

from armfleet.executors import WORKER_ENV

os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="armfleet-bench-xla-")  # empty: a cold run
os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
os.environ["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"] = "0"
os.environ["XLA_FLAGS"] = WORKER_ENV["XLA_FLAGS"]

import jax  # noqa: E402  (after the cache settings)

TINY = {"preset": "quick", "per_platform": 22, "targets": 24, "epochs": 2, "vae_steps": 200, "em_iterations": 10,
        "oracle_steps": 100, "n_test": 1, "scenarios": "a,b,c,d20",
        "methods": "ours,maml"}  # tests/test_reproduce.py's TINY_OPTIONS


class _Compiles(logging.Handler):
    """Collects JAX's 'Finished XLA compilation of NAME in T sec' log lines."""

    def __init__(self):
        super().__init__()
        self.records = []

    def emit(self, record):
        m = re.search(r"Finished XLA compilation of (.*?) in ([0-9.e-]+) sec", record.getMessage())
        if m:
            self.records.append((m.group(1), float(m.group(2))))


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--small", action="store_true", help="scenario (b) with ours alone")
    args = parser.parse_args()
    from armfleet.cli.reproduce import Reproduce
    from armfleet.eval.reproduce import reproduce

    cfg = Reproduce(out=Path("unused"), **TINY).config()
    cfg = (dataclasses.replace(cfg, scenarios=("b",), methods=("ours",), ablation=()) if args.small
           else dataclasses.replace(cfg, ablation=("ours-paper",)))
    jax.config.update("jax_log_compiles", True)
    handler = _Compiles()
    log = logging.getLogger("jax")
    log.addHandler(handler)
    log.setLevel(logging.DEBUG)
    log.propagate = False  # the per-compilation lines are collected, not printed
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        reproduce(Path(tmp) / "run", cfg, preset="quick")
        total = time.perf_counter() - t
    per = collections.defaultdict(lambda: [0.0, 0])
    for name, sec in handler.records:
        per[name][0] += sec
        per[name][1] += 1
    compiled = sum(sec for _, sec in handler.records)
    print(f"run_seconds={total:.1f}")
    print(f"compile_seconds={compiled:.1f}  ({len(handler.records)} compilations, {compiled / total:.0%} of the run)")
    for name, (sec, n) in sorted(per.items(), key=lambda kv: -kv[1][0])[:10]:
        print(f"  {sec:6.2f} s  {n:4d}x  {name}")


if __name__ == "__main__":
    sys.exit(main())
