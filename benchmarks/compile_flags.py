"""Whether an XLA or JAX setting makes the costliest program of the suite and of a cold `reproduce` cheaper to
compile: the meta-training step (the methods' 16 step programs are 82.7-106.6 s of the default suite's 351-393 s of
compile CPU in `benchmarks/suite_compile.py`, by the hour; ours' is timed here), and whether its results keep their
bits.

Each setting compiles the step (`armfleet.meta.make_step`, a chunk of STEP_CHUNK steps, as meta_train_runs runs
it) for ``--runs`` runs at the quick preset's sizes (96 robots x 60 trajectories, meta-batch 8) in a fresh process
with the worker processes' XLA flags plus the setting, no compilation cache, pinned to one core (the suite's cores
are busy: CPU, not wall, is what a setting saves there). Compile CPU is the first chunk's less the second's. The
settings run interleaved, ``--rounds`` times, so that the machine's drift falls on all of them alike; printed:
each one's median compile CPU, its ratio to the default's median in the same run, each round's ratio to that
round's default (the spread), and whether the parameters after two chunks have the default's bits.

Usage: python benchmarks/compile_flags.py [--rounds 3] [--runs 1] [--method ours] [--only "LABEL,LABEL"]
"""

import argparse
import hashlib
import json
import os
import statistics
import subprocess
import sys

#: the settings tried: (label, extra XLA flags, extra environment)
SETTINGS = (
    ("default", "", {}),
    ("no fusion emitters", "--xla_cpu_use_fusion_emitters=false", {}),
    ("no tiled emitter", "--xla_cpu_disable_tiled_emitter=true", {}),
    ("no loop unrolling", "--xla_cpu_disable_loop_unrolling=true", {}),
    ("no SLP vectorizer", "--xla_cpu_disable_slp_vectorizer=true", {}),
    ("optimize for size", "--xla_cpu_optimize_for_size=true", {}),
    ("LLVM cheap passes", "--xla_llvm_disable_expensive_passes=true", {}),
    ("backend opt level 0", "--xla_backend_optimization_level=0", {}),
    ("one codegen split", "--xla_cpu_parallel_codegen_split_count=1", {}),
    ("no full tracebacks", "", {"JAX_INCLUDE_FULL_TRACEBACKS_IN_LOCATIONS": "false"}),
)


def child(method: str, runs: int) -> dict:
    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    import jax
    import numpy as np

    from compile_threads import timed_compile  # this directory's: the same program and timing as compile_threads.py's

    seconds, state = timed_compile(method, runs)
    digest = hashlib.sha256()
    for leaf in jax.tree_util.tree_leaves(state[0]):
        digest.update(np.asarray(leaf).tobytes())
    return {"cpu": seconds["cpu"], "bits": digest.hexdigest()[:16]}


def measure(args, flags: str, env: dict) -> dict:
    from armfleet.executors import WORKER_ENV

    full = {**os.environ, **WORKER_ENV, **env, "JAX_ENABLE_COMPILATION_CACHE": "false"}
    full["XLA_FLAGS"] = f"{WORKER_ENV['XLA_FLAGS']} {flags}".strip()
    cmd = [sys.executable, __file__, "--child", "--method", args.method, "--runs", str(args.runs)]
    run = subprocess.run(cmd, env=full, capture_output=True, text=True)
    if run.returncode != 0:
        sys.exit(f"compiling with {flags or env} failed (rc {run.returncode}): {run.stderr.strip()[-300:]}")
    return json.loads(run.stdout.strip().splitlines()[-1])


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--method", default="ours")
    parser.add_argument("--runs", type=int, default=1)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--only", default="", help="comma-separated labels to run beside the default")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(child(args.method, args.runs)))
        return
    only = {x.strip() for x in args.only.split(",") if x.strip()}
    settings = [s for s in SETTINGS if s[0] == "default" or not only or s[0] in only]
    got = {label: [] for label, _, _ in settings}
    for _ in range(args.rounds):
        for label, flags, env in settings:
            got[label].append(measure(args, flags, env))
    base = statistics.median(r["cpu"] for r in got["default"])
    bits = got["default"][0]["bits"]
    print(f"{args.method} step program, {args.runs} run(s), one core, medians of {args.rounds} interleaved rounds "
          f"(each round's ratio to that round's default in brackets):")
    for label, flags, env in settings:
        cpu = statistics.median(r["cpu"] for r in got[label])
        rounds = sorted(r["cpu"] / d["cpu"] for r, d in zip(got[label], got["default"]))
        same = all(r["bits"] == bits for r in got[label])
        what = flags or " ".join(f"{k}={v}" for k, v in env.items()) or "the workers' flags alone"
        spread = " ".join(f"{x:.2f}" for x in rounds)
        print(f"  {label:20s} {cpu:6.2f} s compile CPU  {cpu / base:5.2f}x default [{spread}]  "
              f"bits {'the same' if same else 'differ'}  ({what})")


if __name__ == "__main__":
    main()
