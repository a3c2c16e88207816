"""How XLA's compilation of one meta-training step program uses this machine's cores: its wall and CPU seconds
alone, pinned to one core, and with two processes compiling it at once (why worker processes buy little on a
cold `reproduce`: README, Measured here).

The program is ours' step (`armfleet.meta.make_step`, a chunk of STEP_CHUNK steps, as meta_train_runs runs it)
for 4 runs at the quick preset's sizes (96 robots x 60 trajectories, meta-batch 8), in fresh processes with
the worker processes' XLA flags and no compilation cache, so it is compiled every time. The seconds are those
of the first call less one later call of the same program (compiling, not running).

Usage: python benchmarks/compile_threads.py [--method ours] [--runs 4]
"""

import argparse
import json
import os
import subprocess
import sys
import time


def quick_step(method: str, runs: int):
    """The training state and bound step (``armfleet.meta.make_step``) of ``runs`` runs of ``method`` at the quick
    preset's sizes: 96 robots x 60 trajectories of random data, meta-batch 8 (also benchmarks/compile_flags.py)."""
    import jax
    import numpy as np

    from armfleet.meta import MethodConfig, TaskData, TrainConfig, make_step
    from armfleet.models.normalize import scales
    from armfleet.robots import PLATFORMS, make_fleet, stack_params

    rng = np.random.default_rng(0)
    robots = make_fleet(PLATFORMS, 24, seed=0)
    n = len(robots)
    home, half = (np.stack(a) for a in zip(*(scales(r) for r in robots)))
    data = TaskData(*(np.asarray(a, np.float32) for a in (
        rng.normal(size=(n, 60, 6)), rng.normal(size=(n, 60, 98)), np.ones((n, 60)))),
        kin=stack_params(robots), home=home, half=half, ends=rng.normal(size=(n, 60, 3)))
    return make_step(MethodConfig(method=method), TrainConfig(meta_batch=8), data, np.tile(np.arange(n), (runs, 1)),
                     keys=jax.random.split(jax.random.PRNGKey(0), runs))


def timed_compile(method: str, runs: int) -> tuple[dict, tuple]:
    """The compile of :func:`quick_step`'s program in this process: two chunks of STEP_CHUNK steps, the first
    compiling and running, the second only running; their difference in wall and CPU seconds, and the training
    state after both (also benchmarks/compile_flags.py)."""
    import jax

    from armfleet.meta.train import STEP_CHUNK

    state, step = quick_step(method, runs)
    timings = []
    for i in range(2):  # the first call compiles and runs; the second only runs
        wall, cpu = time.perf_counter(), time.process_time()
        state, losses = step(state, i * STEP_CHUNK, STEP_CHUNK)
        jax.block_until_ready(losses)
        timings.append((time.perf_counter() - wall, time.process_time() - cpu))
    return {"wall": timings[0][0] - timings[1][0], "cpu": timings[0][1] - timings[1][1]}, state


def child(method: str, runs: int, pin: bool) -> dict:
    if pin:
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    return timed_compile(method, runs)[0]


def spawn(args, pin: bool = False) -> subprocess.Popen:
    from armfleet.executors import WORKER_ENV

    env = {**os.environ, **WORKER_ENV, "JAX_ENABLE_COMPILATION_CACHE": "false"}
    cmd = [sys.executable, __file__, "--child", "--method", args.method, "--runs", str(args.runs)]
    return subprocess.Popen(cmd + (["--pin"] if pin else []), env=env, stdout=subprocess.PIPE, text=True)


def result(proc: subprocess.Popen) -> dict:
    out, _ = proc.communicate()
    if proc.returncode != 0:
        sys.exit(f"a compiling process failed (rc {proc.returncode})")
    return json.loads(out.strip().splitlines()[-1])


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--method", default="ours")
    parser.add_argument("--runs", type=int, default=4)
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--pin", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(child(args.method, args.runs, args.pin)))
        return
    alone = result(spawn(args))
    pinned = result(spawn(args, pin=True))
    both = [result(p) for p in [spawn(args), spawn(args)]]
    print(f"{args.method} step program, {args.runs} runs, on {len(os.sched_getaffinity(0))} cores:")
    print(f"  alone            {alone['wall']:6.2f} s wall  {alone['cpu']:6.2f} s CPU  "
          f"({alone['cpu'] / alone['wall']:.2f} cores)")
    print(f"  pinned to 1 core {pinned['wall']:6.2f} s wall  {pinned['cpu']:6.2f} s CPU  "
          f"({pinned['wall'] / alone['wall']:.2f}x alone)")
    for i, b in enumerate(both):
        print(f"  two at once, #{i + 1} {b['wall']:6.2f} s wall  {b['cpu']:6.2f} s CPU  "
              f"({b['wall'] / alone['wall']:.2f}x alone)")


if __name__ == "__main__":
    main()
