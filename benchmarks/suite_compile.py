"""How much of the default test suite is XLA compiling, and how far compiling alone keeps it from a time goal.

Runs the README's test command (``python -m pytest -m 'not slow' -n 2 --dist loadgroup``, extra arguments
appended) with a ``sitecustomize`` module first on PYTHONPATH, so that every Python process of the suite (the
two pytest-xdist workers, every ``armfleet`` command the tests start and those commands' worker processes)
records, at exit:

* its wall and CPU seconds;
* every XLA compilation (JAX's persistent-cache misses): the program's cache key and name, the wall and the
  process's CPU seconds of the compile, and the test that was running (``PYTEST_CURRENT_TEST``, which a test's
  subprocesses inherit; a session fixture's compiling counts to the test whose set-up built it);
* every load from the persistent compilation cache (a hit): the program's cache key and name and the test;
* JAX's duration events: tracing, lowering, compiling and cache loads, summed, and by function and test.

It prints the suite's wall and CPU, the compile CPU, the distinct programs, the CPU spent compiling a program
that some process had compiled already (two processes at once, before either wrote the cache), and the bound
that compiling alone sets: the distinct programs' compile CPU over the machine's cores. Then the tests and the
programs whose compiling costs most. Run nothing else beside it.

Usage: python benchmarks/suite_compile.py [--top 15] [-- PYTEST_ARGS...]
"""

import argparse
import collections
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SHIM = r'''
import atexit, builtins, json, os, sys, time

_rec = {"compiles": [], "loads": [], "events": {}, "by_fun": {}}
_miss = [None]
_hooked = [False]
_T0 = time.time()


def _test():
    return os.environ.get("PYTEST_CURRENT_TEST", "").rsplit(" (", 1)[0]


def _hook():
    from jax._src import compiler

    hit, miss, compile_ = compiler.log_persistent_cache_hit, compiler.log_persistent_cache_miss, \
        compiler.backend_compile_and_load

    def log_hit(module_name, cache_key):
        _rec["loads"].append([cache_key, module_name, _test()])
        return hit(module_name, cache_key)

    def log_miss(module_name, cache_key):
        _miss[0] = (module_name, cache_key)
        return miss(module_name, cache_key)

    def backend_compile_and_load(*args, **kwargs):
        w, c = time.perf_counter(), time.process_time()
        try:
            return compile_(*args, **kwargs)
        finally:
            if _miss[0] is not None:  # a compile the persistent cache was asked for first (every one, in the suite)
                name, key = _miss[0]
                _rec["compiles"].append([key, name, time.perf_counter() - w, time.process_time() - c, _test()])
            _miss[0] = None

    compiler.log_persistent_cache_hit, compiler.log_persistent_cache_miss = log_hit, log_miss
    compiler.backend_compile_and_load = backend_compile_and_load

    def listen(event, seconds, fun_name=None, **_):
        _rec["events"][event] = _rec["events"].get(event, 0.0) + seconds
        if fun_name is not None:  # tracing and lowering, by function and test
            k = "|".join((event.rsplit("/", 1)[-1], str(fun_name), _test()))
            n, t = _rec["by_fun"].get(k, (0, 0.0))
            _rec["by_fun"][k] = (n + 1, t + seconds)

    import jax.monitoring
    jax.monitoring.register_event_duration_secs_listener(listen)


_import = builtins.__import__


def _hooking_import(name, *args, **kwargs):  # patch once jax's compiler module is importable (not half-initialised)
    module = _import(name, *args, **kwargs)
    if not _hooked[0] and hasattr(sys.modules.get("jax"), "jit") and "jax._src.compiler" in sys.modules:
        _hooked[0] = True
        _hook()
    return module


builtins.__import__ = _hooking_import


@atexit.register
def _write():
    out = {"argv": sys.argv[:3], "wall": time.time() - _T0, "cpu": time.process_time(), **_rec}
    with open(os.path.join(os.environ["ARMFLEET_SUITE_PROFILE"], f"{os.getpid()}.json"), "w") as f:
        json.dump(out, f)
'''


EVENTS = {"tracing": "/jax/core/compile/jaxpr_trace_duration",
          "lowering": "/jax/core/compile/jaxpr_to_mlir_module_duration",
          "compiling": "/jax/core/compile/backend_compile_duration",
          "cache loads": "/jax/compilation_cache/cache_retrieval_time_sec"}


def test_command() -> list[str]:
    """The README's test command, quiet, in this interpreter (extra pytest arguments go after it)."""
    return [sys.executable, "-m", "pytest", "-m", "not slow", "-n", "2", "--dist", "loadgroup", "-q"]


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--top", type=int, default=15, help="tests and programs to list")
    parser.add_argument("pytest_args", nargs="*", help="appended to the test command (after --)")
    args = parser.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="armfleet-suite-compile-"))
    (tmp / "shim").mkdir()
    (tmp / "shim" / "sitecustomize.py").write_text(SHIM)
    (tmp / "profile").mkdir()
    (tmp / "cache").mkdir()
    env = {**os.environ, "ARMFLEET_SUITE_PROFILE": str(tmp / "profile"), "XDG_CACHE_HOME": str(tmp / "cache"),
           "PYTHONPATH": os.pathsep.join(filter(None, [str(tmp / "shim"), os.environ.get("PYTHONPATH")]))}
    env.pop("JAX_COMPILATION_CACHE_DIR", None)  # the suite's own per-session cache (tests/conftest.py)
    cmd = [*test_command(), *args.pytest_args]
    t, c0 = time.perf_counter(), os.times()
    with open(tmp / "pytest.log", "w") as log:
        rc = subprocess.run(cmd, env=env, stdout=log, stderr=subprocess.STDOUT,
                            cwd=Path(__file__).resolve().parent.parent).returncode
    wall, c1 = time.perf_counter() - t, os.times()
    cpu = (c1.children_user - c0.children_user) + (c1.children_system - c0.children_system)
    procs = [json.loads(p.read_text()) for p in (tmp / "profile").glob("*.json")]
    compiles = [r for p in procs for r in p["compiles"]]
    print(f"suite: rc {rc}, {wall:.0f} s wall, {cpu:.0f} s CPU (user + sys of all processes), "
          f"{(tmp / 'pytest.log').read_text().strip().splitlines()[-1]}")
    print(f"processes with JAX: {len(procs)}; their CPU {sum(p['cpu'] for p in procs):.0f} s")
    total = sum(r[3] for r in compiles)
    print(f"XLA compiles: {len(compiles)}, {total:.0f} s CPU ({total / cpu:.0%} of the suite's), "
          f"{sum(r[2] for r in compiles):.0f} s wall; loads from the persistent cache: "
          f"{sum(len(p['loads']) for p in procs)}")
    events = collections.Counter()
    for p in procs:
        events.update(p["events"])
    print("JAX's duration events, wall seconds summed over the processes: " + ", ".join(
        f"{label} {events[name]:.0f} s" for label, name in EVENTS.items()))
    by_key = collections.defaultdict(list)
    for r in compiles:
        by_key[r[0]].append(r)
    first = sum(min(x[3] for x in rs) for rs in by_key.values())
    cores = os.cpu_count()
    print(f"distinct programs: {len(by_key)}, compiled once each: {first:.0f} s CPU; "
          f"compiled again (another process had compiled it too): {total - first:.0f} s CPU")
    print(f"bound from compiling alone: {first:.0f} s CPU / {cores} cores = {first / cores:.0f} s wall "
          f"(goal 360 s for the whole suite)")
    per_file, per_test, per_prog = collections.Counter(), collections.Counter(), collections.Counter()
    for r in compiles:
        test = r[4] or "(outside a test: collection, session fixtures' set-up)"
        per_test[test] += r[3]
        per_file[test.split("::")[0]] += r[3]
        per_prog[r[1]] += r[3]
    print("compile CPU by test file:")
    for name, s in per_file.most_common():
        print(f"  {s:7.1f} s  {name}")
    print(f"the {args.top} tests whose compiling costs most (all their processes):")
    for name, s in per_test.most_common(args.top):
        print(f"  {s:7.1f} s  {name}")
    print(f"the {args.top} programs (by name) whose compiling costs most:")
    for name, s in per_prog.most_common(args.top):
        n = sum(1 for r in compiles if r[1] == name)
        print(f"  {s:7.1f} s  {n:4d}x  {name}")
    staged = collections.Counter()  # tracing and lowering: paid by every process that runs a program, cached or not
    for p in procs:
        for k, (n, t) in p["by_fun"].items():
            event, fun, _ = k.split("|", 2)
            if event in ("jaxpr_trace_duration", "jaxpr_to_mlir_module_duration"):
                staged[fun] += t
    print(f"the {args.top} functions whose tracing and lowering cost most (wall, every process; cached or not):")
    for name, s in staged.most_common(args.top):
        print(f"  {s:7.1f} s  {name}")
    print(f"(raw records: {tmp / 'profile'})")
    return 0 if rc == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
