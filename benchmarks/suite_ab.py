"""The default test suite of two commits, run side by side: the CPU and wall of one against the other's.

This machine's speed drifts by up to 2x within an hour, so two suites timed one after the other compare the hours,
not the code (measured: the same two commits gave 379 s and 684 s of tests back to back). Here both run at once,
on the same cores, so that the drift hits both alike: each commit is cloned into a temporary directory and runs
the README's test command (``python -m pytest -m 'not slow' -n 2 --dist loadgroup``, extra arguments appended)
in this interpreter's environment with ``PYTHONPATH`` set to its clone's ``src`` (which the ``armfleet`` commands
the tests start inherit), its own empty XDG cache, and no pytest cache. Each side's CPU is the user + system
time of its whole process tree (``os.wait4``: the test processes and every command they started).

It prints both sides' wall, CPU and pytest summary, and HEAD's CPU and wall over BASE's. The CPU ratio is the
figure to read: the suite that ends first leaves the cores to the other, so the walls end close together. Both
commits must run in this environment (the same dependencies); run nothing else beside it.

Usage: python benchmarks/suite_ab.py BASE [--head COMMIT] [-- PYTEST_ARGS...]   (default head: the checkout's HEAD)
"""

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from suite_compile import test_command  # this directory: the script's own, first on sys.path

REPO = Path(__file__).resolve().parent.parent


def clone(commit: str, dest: Path) -> str:
    """A clone of this repository at ``commit`` in ``dest``; returns the commit's short hash."""
    subprocess.run(["git", "clone", "-q", str(REPO), str(dest)], check=True)
    subprocess.run(["git", "-C", str(dest), "checkout", "-q", commit], check=True)
    return subprocess.run(["git", "-C", str(dest), "rev-parse", "--short", "HEAD"], check=True, capture_output=True,
                          text=True).stdout.strip()


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("base", help="the baseline commit")
    parser.add_argument("--head", default="HEAD", help="the commit measured against it (default: HEAD)")
    parser.add_argument("pytest_args", nargs="*", help="appended to the test command (after --)")
    args = parser.parse_args()
    if not Path(sys.executable).with_name("armfleet").exists():
        sys.exit(f"error: no armfleet script beside {sys.executable}: run this in the environment the README's "
                 "test command installs")
    tmp = Path(tempfile.mkdtemp(prefix="armfleet-suite-ab-"))
    commits = {}
    for name, ref in (("base", args.base), ("head", args.head)):
        found = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--verify", "-q", f"{ref}^{{commit}}"],
                               capture_output=True, text=True)
        if found.returncode:
            sys.exit(f"error: {ref!r} is not a commit of {REPO}: pass a commit hash, branch or tag")
        commits[name] = found.stdout.strip()
    sides = {name: {"commit": clone(commit, tmp / name)} for name, commit in commits.items()}
    cmd = [*test_command(), "-p", "no:cacheprovider", *args.pytest_args]
    start = time.perf_counter()
    for name, side in sides.items():
        env = {**os.environ, "PYTHONPATH": str(tmp / name / "src"), "XDG_CACHE_HOME": str(tmp / f"{name}-cache")}
        env.pop("JAX_COMPILATION_CACHE_DIR", None)  # each suite's own per-session cache (tests/conftest.py)
        side["log"] = open(tmp / f"{name}.log", "w")
        side["proc"] = subprocess.Popen(cmd, env=env, stdout=side["log"], stderr=subprocess.STDOUT, cwd=tmp / name)
    by_pid = {side["proc"].pid: side for side in sides.values()}
    while by_pid:
        pid, status, usage = os.wait4(-1, 0)
        if pid in by_pid:
            side = by_pid.pop(pid)
            side["proc"].returncode = os.waitstatus_to_exitcode(status)  # reaped here, not by Popen.wait
            side.update(wall=time.perf_counter() - start, cpu=usage.ru_utime + usage.ru_stime,
                        rc=side["proc"].returncode)
            side["log"].close()
    for name, side in sides.items():
        summary = ((tmp / f"{name}.log").read_text().strip().splitlines() or ["(pytest printed nothing)"])[-1]
        print(f"{name} {side['commit']}: rc {side['rc']}, {side['wall']:.1f} s wall, {side['cpu']:.1f} s CPU "
              f"(user + sys of its processes), {summary}")
    base, new = sides["base"], sides["head"]
    print(f"head / base: CPU {new['cpu'] / base['cpu']:.3f}x, wall {new['wall'] / base['wall']:.3f}x "
          f"(logs: {tmp})")
    return 0 if base["rc"] == 0 and new["rc"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
