"""Four measurements behind the IK's speed (``solve_ik``), all on the kinematics benchmark's pairs (100 robots x
200 targets, the first attempt from home), each keeping the IK's bits in view:

1. The chunk size: the jitted DLS program of ``robots.ik`` on chunks of 128-8192 pairs, one call at a time, in
   interleaved rounds: microseconds per pair, and whether its postures equal those of the IK's fixed chunk
   (``IK_CHUNK``) bit for bit.
2. Early exit: once the null-space gain has annealed to zero (iteration 0.7 x iterations), an iteration is a
   function of the posture alone, so a pair whose posture stops changing, bit for bit, could stop with the same
   result. Printed: the iteration of each pair's last change (quantiles), and how many 1024-pair chunks could
   end early (all of their pairs at a fixed point before the last iteration).
3. The first iteration at which each pair is within the IK's tolerance (quantiles): what an exit at the tolerance
   would save; it would change the postures themselves (the later iterations pull them toward home).
4. The iteration count (the null-space gain annealed over the same share of them): ``solve_ik``'s solves/s on every
   core, retries included, at 20-150 iterations against 150 (the count before the default became 50 on these
   figures) in interleaved rounds, its success, and how far its postures are from 150's (degrees, the largest joint
   of each pair).

Usage: python benchmarks/ik_limits.py [--pairs 8192]
"""

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from armfleet.data import TargetConfig, sample_targets
from armfleet.robots import PLATFORMS, make_fleet, solve_ik
from armfleet.robots.ik import IK_CHUNK, IKConfig, _ik_batch, solve_spd3, stack_params
from armfleet.robots.kinematics import KinParams, chain_frames, jacobian_from_frames


def _pairs(robots, targets, n: int | None):
    """The first ``n`` (None: all) (robot, target) pairs, solve_ik's order: parameters, targets, home, limits."""
    targets = np.asarray(targets, np.float64)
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
    params, targets, home, lower, upper = args
    for start in range(0, len(targets) - size + 1, size):
        sl = slice(start, start + size)
        yield (KinParams(*(jnp.asarray(f[sl]) for f in params)), jnp.asarray(targets[sl]), jnp.asarray(home[sl]),
               jnp.asarray(home[sl]), jnp.asarray(lower[sl]), jnp.asarray(upper[sl]))


def chunk_sizes(args, cfg, rounds: int = 5):
    """Each size once per round, the rounds interleaved (this shared machine's speed drifts by the minute): the
    median microseconds a pair and the range of the per-round ratio against IK_CHUNK."""
    n = len(args[1])
    sizes = [size for size in (IK_CHUNK, 128, 256, 512, 2048, 4096, 8192) if n % size == 0]

    def run(size):
        return np.concatenate([np.asarray(_ik_batch(*c, cfg)[0]) for c in _chunks(args, size)])

    postures = {size: run(size) for size in sizes}  # compiles every size first
    times = {size: [] for size in sizes}
    for _ in range(rounds):
        for size in sizes:
            t = time.perf_counter()
            run(size)
            times[size].append(time.perf_counter() - t)
    base = np.array(times[IK_CHUNK])
    for size in sizes:
        ratio = base / np.array(times[size])
        print(f"chunk {size:5d}: {np.median(times[size]) / n * 1e6:6.1f} us a pair (median of {rounds} rounds), "
              f"speed {ratio.min():.2f}-{ratio.max():.2f}x chunk {IK_CHUNK}'s, postures bit for bit those of chunk "
              f"{IK_CHUNK}: {np.array_equal(postures[size], postures[IK_CHUNK])}")


def _last_change(params, target, q0, home, lower, upper, cfg):
    """``robots.ik._ik_one``'s iteration, also returning the last iteration that changed the posture and the first
    whose posture (before its step) was within the tolerance (-1: none)."""
    eye3 = jnp.eye(3, dtype=q0.dtype)

    def body(i, carry):
        q, last, first = carry
        frames = chain_frames(params, q, jnp)
        err = target - frames.points[-1]
        first = jnp.where((first < 0) & (jnp.linalg.norm(err) <= cfg.tolerance), i, first)
        jac = jacobian_from_frames(frames, jnp)
        gain = cfg.null_gain * jnp.maximum(0.0, 1.0 - i / (0.7 * cfg.iterations))
        pull = gain * (home - q)
        dq = jac.T @ solve_spd3(jac @ jac.T + cfg.damping**2 * eye3, err - jac @ pull) + pull
        dq = dq * jnp.minimum(1.0, cfg.max_step / (jnp.linalg.norm(dq) + 1e-12))
        new = jnp.clip(q + dq, lower, upper)
        return new, jnp.where(jnp.any(new != q), i, last), first

    return jax.lax.fori_loop(0, cfg.iterations, body, (q0, -1, -1))


def fixed_points(args, cfg):
    last_change = jax.jit(jax.vmap(_last_change, in_axes=(0,) * 6 + (None,)), static_argnums=6)
    lasts, firsts, same = [], [], True
    for c in _chunks(args, IK_CHUNK):
        q, last, first = last_change(*c, cfg)
        same &= bool(np.array_equal(np.asarray(q), np.asarray(_ik_batch(*c, cfg)[0])))
        lasts.append(np.asarray(last))
        firsts.append(np.asarray(first))
    lasts, firsts = np.stack(lasts), np.concatenate(firsts)
    quantiles = np.percentile(lasts, [10, 50, 90, 100]).astype(int).tolist()
    print(f"iteration of a pair's last change (of 0-{cfg.iterations - 1}; the gain is 0 from "
          f"{int(np.ceil(0.7 * cfg.iterations))}): quantiles 10/50/90/100% {quantiles}; still changing in the "
          f"last iteration: {np.mean(lasts == cfg.iterations - 1):.1%}; chunks that could end early: "
          f"{int(np.sum(lasts.max(axis=1) < cfg.iterations - 1))} of {len(lasts)} (postures the IK's: {same})")
    within = firsts[firsts >= 0]
    print(f"first iteration within {cfg.tolerance * 1e3:g} mm: quantiles 50/90/99/100% "
          f"{np.percentile(within, [50, 90, 99, 100]).astype(int).tolist()}, mean {within.mean():.1f}; never: "
          f"{np.mean(firsts < 0):.2%} of {firsts.size} pairs")


#: the IK's iteration count before the default became 50: the baseline of part 4
PREVIOUS_ITERATIONS = 150


def iterations(robots, targets, counts=(20, 30, 50, 75), rounds: int = 3):
    """Each count once per round, the rounds interleaved as in :func:`chunk_sizes`; the baseline: 150."""
    baseline = PREVIOUS_ITERATIONS
    cfgs = {count: IKConfig(iterations=count) for count in (baseline, *counts)}
    out, times = {}, {count: [] for count in cfgs}
    for count, cfg in cfgs.items():
        out[count] = solve_ik(robots, targets, key=jax.random.PRNGKey(0), cfg=cfg)  # compiles
    for _ in range(rounds):
        for count, cfg in cfgs.items():
            t = time.perf_counter()
            solve_ik(robots, targets, key=jax.random.PRNGKey(0), cfg=cfg)
            times[count].append(time.perf_counter() - t)
    base = np.array(times[baseline])
    for count, cfg in cfgs.items():
        q, err = out[count]
        ratio = base / np.array(times[count])
        deg = np.degrees(np.abs(q - out[baseline][0])).max(axis=-1)
        mark = " (the default)" if count == IKConfig().iterations else ""
        print(f"{count:3d} iterations{mark}: {err.size / np.median(times[count]):.3e} solves/s (median of {rounds} "
              f"rounds; {ratio.min():.2f}-{ratio.max():.2f}x {baseline}'s), success "
              f"{(err <= cfg.tolerance).mean():.4f}, postures from {baseline}'s: median {np.median(deg):.3f} deg, "
              f"99% {np.percentile(deg, 99):.2f}, max {deg.max():.2f}")


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--pairs", type=int, default=8192, help="pairs for the chunk sizes (a multiple of 8192)")
    a = parser.parse_args()
    cfg = IKConfig()
    robots = make_fleet(PLATFORMS, 25, seed=0)
    targets = sample_targets(TargetConfig(count=200), key=jax.random.PRNGKey(1))
    chunk_sizes(_pairs(robots, targets, a.pairs), cfg)
    fixed_points(_pairs(robots, targets, None), cfg)
    iterations(robots, targets)


if __name__ == "__main__":
    main()
