"""The README's "Your own robot" commands as written, timed one by one, in a fresh directory with an empty XLA
compilation cache (what a first run on a new machine pays), then `armfleet adapt` again with the cache that run
filled (what every later adaptation on the machine pays; the CLI keeps its cache in ~/.cache/armfleet/xla).

The commands are read from the README (`tests/test_readme.py`'s reader, which runs them in the test suite), so
the figures are those of the commands a user types. Run nothing else beside it: they are wall seconds.

Usage: python benchmarks/own_robot_cold.py
"""

import importlib.util
import os
import shlex
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _test_readme():
    spec = importlib.util.spec_from_file_location("test_readme", ROOT / "tests" / "test_readme.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


README = _test_readme()  # its section_commands (the README's commands) and run_in (one of them, as written)


def timed(command: str, cwd: Path) -> float:
    t = time.perf_counter()
    proc = README.run_in(cwd, command)
    seconds = time.perf_counter() - t
    if proc.returncode != 0:
        sys.exit(f"{command}: rc {proc.returncode}: {proc.stderr.strip().splitlines()[-1]}")
    return seconds


def main():
    commands = README.section_commands("Your own robot")
    with tempfile.TemporaryDirectory(prefix="armfleet-own-robot-") as tmp:
        tmp = Path(tmp)
        shutil.copytree(ROOT / "examples", tmp / "examples")
        os.environ["JAX_COMPILATION_CACHE_DIR"] = str(tmp / "xla")  # the commands' cache (they inherit it)
        total = 0.0
        print("the README's Your own robot commands, an empty XLA cache:")
        for command in commands:
            seconds = timed(command, tmp)
            total += seconds
            print(f"  {seconds:6.1f} s  {command.split(' --')[0]}")
        print(f"  {total:6.1f} s  in all")
        adapt = next(c for c in commands if shlex.split(c)[:2] == ["armfleet", "adapt"])
        out = shlex.split(adapt)[shlex.split(adapt).index("--out") + 1]
        shutil.rmtree(tmp / out)
        print(f"  {timed(adapt, tmp):6.1f} s  armfleet adapt again, the cache warm")


if __name__ == "__main__":
    main()
