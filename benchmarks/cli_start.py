"""How long a process takes to start: `armfleet --help`, the CLI's imports, and the imports that dominated them
(every `armfleet` command, every worker process and every CLI call of the test suite pays this once).

Prints the median of ``--repeat`` fresh interpreters per figure, and the installed ml_dtypes version (0.7.0 took
0.8-1.3 s to import on a 2-core machine, 0.6.0 0.01 s: why pyproject.toml keeps it below 0.7).

Usage: python benchmarks/cli_start.py [--repeat 5]
"""

import argparse
import statistics
import subprocess
import sys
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


if __name__ == "__main__":
    main()
