"""How long a process takes to start: `armfleet --help`, the CLI's imports, and the imports that dominated them
(every `armfleet` command, every worker process and every CLI call of the test suite pays this once).

Prints the median of ``--repeat`` fresh interpreters per figure, and the installed ml_dtypes version (0.7.0 took
0.8-1.3 s to import on a 2-core machine, 0.6.0 0.01 s: why pyproject.toml keeps it below 0.7).

Then `armfleet --help` with and without the bytecode of what it imports, interleaved, wall and CPU: with it (a
``PYTHONPYCACHEPREFIX`` directory that one run filled) against none (``PYTHONDONTWRITEBYTECODE=1`` and an empty
prefix: every module compiled from source, as every process of the test suite did where that variable is set and
the venv was installed with ``pip install --no-compile``, before tests/conftest.py gave the session a prefix of
its own), and the ratio.

Usage: python benchmarks/cli_start.py [--repeat 5]
"""

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

PROBES = {
    "import ml_dtypes": "import ml_dtypes",
    "import scipy.stats": "import scipy.stats",
    "import jax": "import jax",
    "import armfleet.cli.main": "import armfleet.cli.main",
}


def _seconds(argv) -> float:
    t = time.perf_counter()
    subprocess.run(argv, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t


def _wall_cpu(argv, env) -> tuple[float, float]:
    """Wall and CPU (user + system) seconds of one process."""
    t = time.perf_counter()
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    _, status, usage = os.wait4(proc.pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0, argv
    return time.perf_counter() - t, usage.ru_utime + usage.ru_stime


def bytecode(script: str, repeat: int) -> None:
    """`armfleet --help` with its imports' bytecode against without any, ``repeat`` interleaved rounds."""
    base = {k: v for k, v in os.environ.items() if k not in ("PYTHONDONTWRITEBYTECODE", "PYTHONPYCACHEPREFIX")}
    with tempfile.TemporaryDirectory() as warm, tempfile.TemporaryDirectory() as empty:
        with_pyc = {**base, "PYTHONPYCACHEPREFIX": warm}
        without = {**base, "PYTHONPYCACHEPREFIX": empty, "PYTHONDONTWRITEBYTECODE": "1"}
        _wall_cpu([script, "--help"], with_pyc)  # fills the warm prefix
        rounds = [(_wall_cpu([script, "--help"], with_pyc), _wall_cpu([script, "--help"], without))
                  for _ in range(repeat)]
    (w1, c1), (w0, c0) = ([statistics.median(r[i][j] for r in rounds) for j in (0, 1)] for i in (0, 1))
    print(f"armfleet --help with its bytecode: {w1:.2f} s wall, {c1:.2f} s CPU; compiling every module from "
          f"source: {w0:.2f} s wall, {c0:.2f} s CPU ({c0 / c1:.1f}x the CPU; medians of {repeat} interleaved rounds)")


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    import ml_dtypes

    print(f"ml_dtypes={ml_dtypes.__version__}")
    base = statistics.median(_seconds([sys.executable, "-c", "pass"]) for _ in range(args.repeat))
    print(f"python -c pass: {base:.2f} s (the interpreter alone; the figures below include it)")
    for name, code in PROBES.items():
        s = statistics.median(_seconds([sys.executable, "-c", code]) for _ in range(args.repeat))
        print(f"{name}: {s:.2f} s")
    script = str(Path(sys.executable).with_name("armfleet"))  # this interpreter's install, as the tests run it
    s = statistics.median(_seconds([script, "--help"]) for _ in range(args.repeat))
    print(f"armfleet --help: {s:.2f} s")
    bytecode(script, args.repeat)


if __name__ == "__main__":
    main()
