"""Steady-state time of one meta-training step of the real training code (armfleet.meta.make_step).

Usage: python benchmarks/meta_step.py --method ours|maml|versa|avi --meta-batch B
Synthetic data of the paper's shapes (400 robots x 200 trajectories). --runs S times S independent trainings
vmapped in one step (as `armfleet reproduce` runs the splits of a scenario); prints ms_per_step last.
"""

import argparse
import time

import jax
import numpy as np

from armfleet.meta import METHODS, MethodConfig, TaskData, TrainConfig, make_step
from armfleet.models.normalize import scales
from armfleet.robots import PLATFORMS, make_fleet, stack_params


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--method", choices=METHODS, default="ours")
    parser.add_argument("--meta-batch", type=int, default=32)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--runs", type=int, default=1)
    parser.add_argument("--end-weight", type=float, default=TrainConfig.end_weight,
                        help="weight of the task-space term (0: the paper's loss alone)")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    robots = make_fleet(PLATFORMS, 100, seed=0)
    home, half = (np.stack(a) for a in zip(*(scales(r) for r in robots)))
    data = TaskData(*(np.asarray(a, np.float32) for a in (
        rng.normal(size=(400, 200, 6)), rng.normal(size=(400, 200, 98)), np.ones((400, 200)))),
        kin=stack_params(robots), home=home, half=half, ends=rng.normal(size=(400, 200, 3)))
    method = MethodConfig(method=args.method)
    ids = np.tile(np.arange(400), (args.runs, 1))
    keys = jax.random.split(jax.random.PRNGKey(0), args.runs)
    state, step = make_step(method, TrainConfig(meta_batch=args.meta_batch, end_weight=args.end_weight), data, ids,
                            keys=keys)
    for i in range(5):  # compile and warm up
        state, loss = step(state, i)
    loss.block_until_ready()
    t = time.perf_counter()
    for i in range(args.steps):
        state, loss = step(state, 100 + i)
    loss.block_until_ready()
    ms = 1000 * (time.perf_counter() - t) / args.steps
    print(f"method={args.method} meta_batch={args.meta_batch} runs={args.runs} end_weight={args.end_weight}")
    print(f"ms_per_step={ms:.3f}")


if __name__ == "__main__":
    main()
