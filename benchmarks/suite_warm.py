"""How much of the default test suite's time XLA compiling takes: the suite run twice in a row with one
compilation cache, cold (every program compiled) then warm (every program loaded from the cache).

The README's test command (``python -m pytest -m 'not slow' -n 2 --dist loadgroup``, extra arguments appended)
runs twice with ``JAX_COMPILATION_CACHE_DIR`` set to one new directory, which the suite's processes and every
``armfleet`` command they start use instead of their per-session cache (``tests/conftest.py``). The warm run still
traces and lowers every program (the cache key needs it) and runs everything else as the cold one does, so the
difference is the compiling alone, and the warm run's time is the floor that no reduction of compiling can go
below. Both runs in one call, back to back, because this machine's speed drifts by up to 2x over an hour. Run
nothing else beside it.

Usage: python benchmarks/suite_warm.py [-- PYTEST_ARGS...]
"""

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from suite_compile import test_command  # this directory: the script's own, first on sys.path


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("pytest_args", nargs="*", help="appended to the test command (after --)")
    args = parser.parse_args()
    cache = tempfile.mkdtemp(prefix="armfleet-suite-warm-")
    env = {**os.environ, "JAX_COMPILATION_CACHE_DIR": cache}
    cmd = [*test_command(), "-p", "no:cacheprovider", *args.pytest_args]
    walls = {}
    for run in ("cold", "warm"):
        t = time.perf_counter()
        out = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=Path(__file__).resolve().parent.parent)
        walls[run] = time.perf_counter() - t
        last = (out.stdout.strip().splitlines() or ["(no output)"])[-1]
        print(f"{run}: rc {out.returncode}, {walls[run]:.0f} s wall, {last}")
        if out.returncode != 0:
            return 1
    print(f"compiling: {walls['cold'] - walls['warm']:.0f} s of the cold run's {walls['cold']:.0f} s "
          f"({1 - walls['warm'] / walls['cold']:.0%}); warm/cold {walls['warm'] / walls['cold']:.2f}")
    print(f"(the cache: {cache})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
