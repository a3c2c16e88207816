"""FK poses/s (batch 100k, jitted JAX, float32) and IK solves/s (400 robots x 200 targets style batch), each the
best of several runs.

Baselines in the same run: the float64 NumPy FK of ``Robot.fk`` on the same batch; the IK on one thread.
Usage: python benchmarks/kinematics.py
"""

import time

import jax
import jax.numpy as jnp
import numpy as np

from armfleet.robots import PLATFORMS, fk_jit, load, make_fleet, solve_ik
from armfleet.data import TargetConfig, sample_targets
from armfleet.executors.threads import cpu_threads


def best_of(fn, repeats=5):
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def main():
    n = 100_000
    robot = load("panda")
    q = np.random.default_rng(0).uniform(robot.lower, robot.upper, (n, 7))
    params = type(robot.kin_params())(*(jnp.asarray(a, jnp.float32) for a in robot.kin_params()))
    qj = jnp.asarray(q, jnp.float32)
    fk_jit(params, qj).block_until_ready()
    t_jax = best_of(lambda: fk_jit(params, qj).block_until_ready())
    t_np = best_of(lambda: robot.fk(q), repeats=2)
    print(f"fk_jax_poses_per_s={n / t_jax:.3e}")
    print(f"fk_numpy_float64_poses_per_s={n / t_np:.3e}  (jax/numpy ratio {t_np / t_jax:.1f}x)")

    robots = make_fleet(PLATFORMS, 25, seed=0)
    targets = sample_targets(TargetConfig(count=200), key=jax.random.PRNGKey(1))
    solve_ik(robots[:4], targets[:10], key=jax.random.PRNGKey(0))  # compile the common shapes
    times, out = {}, {}
    for threads in (1, None):  # baseline in the same run: one thread (the chunks in sequence, as before)
        # the best of 3, as for the FK (a shared 2-core machine's single runs varied by 25%)
        def solve(threads=threads):
            out["ik"] = solve_ik(robots, targets, key=jax.random.PRNGKey(0), threads=threads)

        times[threads] = best_of(solve, repeats=3)
    _, err = out["ik"]
    print(f"ik_solves_per_s={err.size / times[None]:.3e}  ({err.size} solves on {cpu_threads()} threads, success "
          f"{(err <= 1e-3).mean():.4f}; one thread {err.size / times[1]:.3e}, ratio {times[1] / times[None]:.2f}x)")


if __name__ == "__main__":
    main()
