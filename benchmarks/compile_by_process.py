"""Where a cold `armfleet reproduce` spends its time, process by process: each process's wall and CPU seconds,
its XLA compiling (JAX's compile events: compilations and cache loads, seconds and count), its tracing and
lowering, and the call sites in armfleet whose programs took longest to compile.

The run is the installed `armfleet reproduce --preset P` (default: quick, the CLI's default executor) in a fresh
directory with an empty compilation cache, as a first run on a new machine. Every process it starts (the
dataset's and the grid's workers) is measured by a `sitecustomize` module put first on their PYTHONPATH, which
registers a listener for JAX's duration events and a handler for JAX's compile log (`JAX_LOG_COMPILES=1`) and
writes one file per process at exit. Run nothing else beside it.

Usage: python benchmarks/compile_by_process.py [--preset quick] [--executor processes] [--sites 8]
"""

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ARMFLEET = str(Path(sys.executable).with_name("armfleet"))

SHIM = r'''
import atexit, builtins, collections, logging, os, re, sys, time, traceback

_events, _counts = collections.defaultdict(float), collections.Counter()
_sites, _site_counts = collections.defaultdict(float), collections.Counter()
_last, _hooked = [None], [False]


def _listen(event, seconds, **_):
    _events[event] += seconds
    _counts[event] += 1


class _Log(logging.Handler):  # "Compiling NAME ..." (with the call stack), then "Finished XLA compilation ..."
    def emit(self, record):
        try:
            msg = record.getMessage()
        except Exception:
            return
        if msg.startswith("Compiling "):
            frames = [f for f in traceback.extract_stack() if "/armfleet/" in f.filename]
            site = " < ".join(f"{f.filename.split('/armfleet/')[-1]}:{f.lineno}" for f in frames[-2:][::-1])
            _last[0] = f"{msg.split()[1]} @ {site or '?'}"
        m = re.match(r"Finished XLA compilation of \S+ in ([0-9.]+) sec", msg)
        if m and _last[0]:
            _sites[_last[0]] += float(m.group(1))
            _site_counts[_last[0]] += 1


_import = builtins.__import__


def _hooking_import(name, *args, **kwargs):  # register once jax.monitoring is importable (not half-initialised)
    module = _import(name, *args, **kwargs)
    mon = sys.modules.get("jax.monitoring")
    ready = hasattr(mon, "register_event_duration_secs_listener") and hasattr(sys.modules.get("jax"), "jit")
    if ready and not _hooked[0]:
        _hooked[0] = True
        mon.register_event_duration_secs_listener(_listen)
        for logger in ("jax._src.interpreters.pxla", "jax._src.dispatch"):
            logging.getLogger(logger).addHandler(_Log())
    return module


builtins.__import__ = _hooking_import
_T0 = time.time()


@atexit.register
def _write():
    if not _hooked[0]:
        return
    with open(os.path.join(os.environ["ARMFLEET_PROFILE_DIR"], f"{os.getpid()}.txt"), "w") as f:
        f.write(f"wall {time.time() - _T0:.2f} cpu {time.process_time():.2f}\n")
        for k, v in _events.items():
            f.write(f"event\t{k}\t{v:.3f}\t{_counts[k]}\n")
        for k, v in _sites.items():
            f.write(f"site\t{k}\t{v:.3f}\t{_site_counts[k]}\n")
'''

EVENTS = {"compile": "/jax/core/compile/backend_compile_duration", "trace": "/jax/core/compile/jaxpr_trace_duration",
          "lower": "/jax/core/compile/jaxpr_to_mlir_module_duration"}


def read(path: Path) -> dict:
    lines = path.read_text().splitlines()
    wall, cpu = (float(x) for x in lines[0].split()[1::2])
    events, sites = {}, {}
    for line in lines[1:]:
        kind, name, seconds, count = line.split("\t")
        (events if kind == "event" else sites)[name] = (float(seconds), int(count))
    return {"pid": path.stem, "wall": wall, "cpu": cpu, "events": events, "sites": sites}


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--preset", default="quick")
    parser.add_argument("--executor", default="processes")
    parser.add_argument("--sites", type=int, default=8, help="call sites to list per process")
    args = parser.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="armfleet-compile-by-process-"))
    (tmp / "shim").mkdir()
    (tmp / "shim" / "sitecustomize.py").write_text(SHIM)
    (tmp / "profile").mkdir()
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(tmp / "shim"), os.environ.get("PYTHONPATH")])),
           "ARMFLEET_PROFILE_DIR": str(tmp / "profile"), "JAX_LOG_COMPILES": "1",
           "JAX_COMPILATION_CACHE_DIR": str(tmp / "xla")}
    t = time.perf_counter()
    with open(tmp / "stderr.log", "w") as err:
        proc = subprocess.run([ARMFLEET, "reproduce", "--preset", args.preset, "--executor", args.executor,
                               "--out", str(tmp / "run")], env=env, stdout=subprocess.DEVNULL, stderr=err)
    seconds = time.perf_counter() - t
    if proc.returncode != 0:
        sys.exit(f"armfleet reproduce: rc {proc.returncode} (its stderr: {tmp / 'stderr.log'})")
    runs = sorted((read(p) for p in (tmp / "profile").glob("*.txt")), key=lambda r: int(r["pid"]))
    print(f"reproduce --preset {args.preset} --executor {args.executor}, cold: {seconds:.1f} s wall "
          f"(run directory and logs: {tmp})")
    print(f"{'process':>8} {'wall s':>7} {'cpu s':>7} {'compile s (n)':>15} {'trace s':>8} {'lower s':>8}")
    for r in runs:
        (c, n), (tr, _), (lo, _) = (r["events"].get(EVENTS[k], (0.0, 0)) for k in ("compile", "trace", "lower"))
        print(f"{r['pid']:>8} {r['wall']:7.1f} {r['cpu']:7.1f} {c:9.1f} ({n:4d}) {tr:8.1f} {lo:8.1f}")
    for r in runs:
        if not r["sites"]:
            continue
        print(f"\nprocess {r['pid']}: the programs that took longest to compile or load, by call site")
        for name, (s, n) in sorted(r["sites"].items(), key=lambda kv: -kv[1][0])[:args.sites]:
            print(f"  {s:7.2f} s {n:4d}x  {name}")


if __name__ == "__main__":
    main()
