"""Two measurements behind the IK's speed (``solve_ik``), both on the kinematics benchmark's pairs (100 robots x
200 targets, the first attempt from home), each keeping the IK's bits in view:

1. The chunk size: the jitted DLS program of ``robots.ik`` on chunks of 128-8192 pairs, one call at a time, the
   best of 3: microseconds per pair, and whether its postures equal those of the IK's fixed chunk (``IK_CHUNK``)
   bit for bit.
2. Early exit: once the null-space gain has annealed to zero (iteration 0.7 x iterations), an iteration is a
   function of the posture alone, so a pair whose posture stops changing, bit for bit, could stop with the same
   result. Printed: the iteration of each pair's last change (quantiles), and how many 1024-pair chunks could
   end early (all of their pairs at a fixed point before the last iteration).

Usage: python benchmarks/ik_limits.py [--pairs 8192]
"""

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from armfleet.data import TargetConfig, sample_targets
from armfleet.robots import PLATFORMS, make_fleet
from armfleet.robots.ik import IK_CHUNK, IKConfig, _ik_batch, solve_spd3, stack_params
from armfleet.robots.kinematics import KinParams, chain_frames, jacobian_from_frames


def _pairs(n: int | None):
    robots = make_fleet(PLATFORMS, 25, seed=0)
    targets = np.asarray(sample_targets(TargetConfig(count=200), key=jax.random.PRNGKey(1)), np.float64)
    ri = np.repeat(np.arange(len(robots)), len(targets))
    n = len(ri) if n is None else min(n, len(ri))
    ri = ri[:n]
    params = stack_params(robots, np.float64)
    params = KinParams(*(f.astype(np.float32)[ri] for f in params))
    home, lower, upper = (np.stack([getattr(r, f) for r in robots]).astype(np.float32)[ri]
                          for f in ("home", "lower", "upper"))
    flat = np.tile(targets, (len(robots), 1))[:n].astype(np.float32)
    return params, flat, home, lower, upper


def _chunks(args, size):
    n = len(args[1])
    for start in range(0, n - size + 1, size):
        sl = slice(start, start + size)
        params, targets, home, lower, upper = args
        yield (KinParams(*(jnp.asarray(f[sl]) for f in params)), jnp.asarray(targets[sl]), jnp.asarray(home[sl]),
               jnp.asarray(home[sl]), jnp.asarray(lower[sl]), jnp.asarray(upper[sl]))


def chunk_sizes(args, cfg):
    n = len(args[1])
    ref = None
    for size in (IK_CHUNK, 128, 256, 512, 2048, 4096, 8192):
        if n % size:
            continue

        def run(size=size):
            return np.concatenate([np.asarray(_ik_batch(*c, cfg)[0]) for c in _chunks(args, size)])

        q = run()
        times = []
        for _ in range(3):
            t = time.perf_counter()
            run()
            times.append(time.perf_counter() - t)
        ref = q if ref is None else ref
        print(f"chunk {size:5d}: {min(times) / n * 1e6:6.1f} us a pair, postures bit for bit those of chunk "
              f"{IK_CHUNK}: {np.array_equal(q, ref)}")


def _last_change(params, target, q0, home, lower, upper, cfg):
    """``robots.ik._ik_one``'s iteration, also returning the last iteration that changed the posture."""
    eye3 = jnp.eye(3, dtype=q0.dtype)

    def body(i, carry):
        q, last = carry
        frames = chain_frames(params, q, jnp)
        err = target - frames.points[-1]
        jac = jacobian_from_frames(frames, jnp)
        gain = cfg.null_gain * jnp.maximum(0.0, 1.0 - i / (0.7 * cfg.iterations))
        pull = gain * (home - q)
        dq = jac.T @ solve_spd3(jac @ jac.T + cfg.damping**2 * eye3, err - jac @ pull) + pull
        dq = dq * jnp.minimum(1.0, cfg.max_step / (jnp.linalg.norm(dq) + 1e-12))
        new = jnp.clip(q + dq, lower, upper)
        return new, jnp.where(jnp.any(new != q), i, last)

    return jax.lax.fori_loop(0, cfg.iterations, body, (q0, -1))


def fixed_points(args, cfg):
    last_change = jax.jit(jax.vmap(_last_change, in_axes=(0,) * 6 + (None,)), static_argnums=6)
    lasts, same = [], True
    for c in _chunks(args, IK_CHUNK):
        q, last = last_change(*c, cfg)
        same &= bool(np.array_equal(np.asarray(q), np.asarray(_ik_batch(*c, cfg)[0])))
        lasts.append(np.asarray(last))
    lasts = np.stack(lasts)
    quantiles = np.percentile(lasts, [10, 50, 90, 100]).astype(int).tolist()
    print(f"iteration of a pair's last change (of 0-{cfg.iterations - 1}; the gain is 0 from "
          f"{int(np.ceil(0.7 * cfg.iterations))}): quantiles 10/50/90/100% {quantiles}; still changing in the "
          f"last iteration: {np.mean(lasts == cfg.iterations - 1):.1%}; chunks that could end early: "
          f"{int(np.sum(lasts.max(axis=1) < cfg.iterations - 1))} of {len(lasts)} (postures the IK's: {same})")


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--pairs", type=int, default=8192, help="pairs for the chunk sizes (a multiple of 8192)")
    a = parser.parse_args()
    cfg = IKConfig()
    chunk_sizes(_pairs(a.pairs), cfg)
    fixed_points(_pairs(None), cfg)


if __name__ == "__main__":
    main()
