"""`armfleet reproduce --preset quick` from an empty XLA compilation cache (the README's quick-run figure), through
each executor given, back to back in this run: wall seconds, the ratio against the first (default: only the CLI's
default, worker processes), and whether the results are the same (results.json, the command line aside).

Each run is the installed `armfleet` command in a fresh run directory with its own empty compilation cache, so
every program is compiled once in it (what a first run on a new machine pays). Run nothing else beside it: the
figures are wall times on this machine's cores.

Usage: python benchmarks/quick_cold.py [--executors processes[,local]] [--preset quick]
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ARMFLEET = str(Path(sys.executable).with_name("armfleet"))


def run(executor: str, preset: str, tmp: Path) -> tuple[float, dict]:
    out, cache = tmp / f"run-{executor}", tmp / f"xla-{executor}"
    env = {**os.environ, "JAX_COMPILATION_CACHE_DIR": str(cache)}
    t = time.perf_counter()
    proc = subprocess.run([ARMFLEET, "reproduce", "--preset", preset, "--executor", executor, "--out", str(out)],
                          env=env, capture_output=True, text=True)
    seconds = time.perf_counter() - t
    if proc.returncode != 0:
        sys.exit(f"{executor}: rc {proc.returncode}: {proc.stderr.strip().splitlines()[-1]}")
    results = json.loads((out / "results.json").read_text())
    results.pop("command")
    return seconds, results


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--executors", default="processes", help="comma-separated; the first is the baseline")
    parser.add_argument("--preset", default="quick")
    args = parser.parse_args()
    names = [n.strip() for n in args.executors.split(",") if n.strip()]
    with tempfile.TemporaryDirectory(prefix="armfleet-bench-") as tmp:
        runs = {name: run(name, args.preset, Path(tmp)) for name in names}
    base_s, base_results = runs[names[0]]
    for name, (seconds, results) in runs.items():
        ours = results["scenarios"].get("b", {}).get("methods", {}).get("ours", {}).get("mean_cm")
        print(f"{name:10s} {seconds:7.1f} s  {base_s / seconds:5.2f}x the {names[0]} run's speed  "
              f"results {'the same' if results == base_results else 'DIFFER'}  (ours in b: {ours:.2f} cm)")


if __name__ == "__main__":
    sys.exit(main())
