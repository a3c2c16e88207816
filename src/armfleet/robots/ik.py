"""Batched damped-least-squares inverse kinematics for position targets, in JAX.

One iteration, with e = x* - p(q) the position error and J the positional Jacobian (3 x 7):

    J+   = J^T (J J^T + lambda^2 I)^-1                      (damped pseudo-inverse)
    dq   = J+ e + (I - J+ J) k (q_home - q)                 (task step + null-space pull to home)
    q   <- clip(q + clip_norm(dq, max_step), lower, upper)  (hard joint limits)

The null-space gain k is annealed to zero over the iterations so the last ones only reduce the task error. The
pull to the home posture makes the same target give similar postures on similar robots, which keeps the
trajectories of a fleet consistent. Failures (error above tolerance) are retried from random starts.
"""

from __future__ import annotations

import dataclasses
import zlib
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from armfleet.errors import ConfigError, UnreachableError
from armfleet.executors.threads import thread_map
from armfleet.robots.kinematics import KinParams, chain_frames, jacobian_from_frames


@dataclasses.dataclass(frozen=True)
class IKConfig:
    """Settings of :func:`solve_ik`. tolerance in metres; damping in metres; max_step in radians.

    iterations: 50, where it was 150: the median pair is within ``tolerance`` after 3 and all by 79 of 150, and 50
    give 2.4x the solves/s with every pair solved and postures within 0.31 degrees of 150's
    (``benchmarks/ik_limits.py``); the gain anneals over the same share of them.
    """

    iterations: int = 50
    damping: float = 0.03
    null_gain: float = 0.2
    max_step: float = 0.25
    tolerance: float = 1e-3
    restarts: int = 6

    def __post_init__(self):
        if self.iterations < 1 or self.restarts < 0 or not (self.tolerance > 0 and self.damping > 0):
            raise ConfigError(f"invalid IK config {self}: iterations >= 1, restarts >= 0, positive tolerances")


def solve_spd3(a, v):
    """x = A^-1 v for symmetric positive-definite A (..., 3, 3) and v (..., 3), by cofactors.

    Closed form, so a batch of them is elementwise arithmetic (a batched LU under ``vmap`` is several times slower
    on the CPU). For A = J J^T + lambda^2 I, det A >= lambda^6 > 0.
    """
    a00, a01, a02, a11, a12, a22 = a[..., 0, 0], a[..., 0, 1], a[..., 0, 2], a[..., 1, 1], a[..., 1, 2], a[..., 2, 2]
    c00, c01, c02 = a11 * a22 - a12 * a12, a02 * a12 - a01 * a22, a01 * a12 - a02 * a11
    c11, c12, c22 = a00 * a22 - a02 * a02, a01 * a02 - a00 * a12, a00 * a11 - a01 * a01
    det = a00 * c00 + a01 * c01 + a02 * c02
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    return jnp.stack([c00 * x + c01 * y + c02 * z, c01 * x + c11 * y + c12 * z, c02 * x + c12 * y + c22 * z],
                     axis=-1) / det[..., None]


def _ik_one(params: KinParams, target, q0, home, lower, upper, cfg: IKConfig):
    """One target: the iteration of the module docstring, with J+ e = J^T A^-1 e (A = J J^T + lambda^2 I) and
    (I - J+ J) v = v - J^T A^-1 (J v) (the same maths in fewer operations)."""
    eye3 = jnp.eye(3, dtype=q0.dtype)

    def body(i, q):
        frames = chain_frames(params, q, jnp)
        err = target - frames.points[-1]
        jac = jacobian_from_frames(frames, jnp)  # (3, 7)
        gain = cfg.null_gain * jnp.maximum(0.0, 1.0 - i / (0.7 * cfg.iterations))
        pull = gain * (home - q)
        dq = jac.T @ solve_spd3(jac @ jac.T + cfg.damping**2 * eye3, err - jac @ pull) + pull
        norm = jnp.linalg.norm(dq)
        dq = dq * jnp.minimum(1.0, cfg.max_step / (norm + 1e-12))
        return jnp.clip(q + dq, lower, upper)

    q = jax.lax.fori_loop(0, cfg.iterations, body, q0)
    return q, jnp.linalg.norm(target - chain_frames(params, q, jnp).points[-1])


@partial(jax.jit, static_argnames="cfg")
def _ik_batch(params, targets, q0, home, lower, upper, cfg: IKConfig):
    """Every argument has a leading batch axis B (params gathered per item) -> q (B, 7), err (B,)."""
    return jax.vmap(_ik_one, in_axes=(0, 0, 0, 0, 0, 0, None))(params, targets, q0, home, lower, upper, cfg)


def robot_id(robot) -> int:
    """A stable 31-bit id of a robot (from its name) for ``fold_in``: per-robot randomness."""
    return zlib.crc32(robot.name.encode()) & 0x7FFFFFFF


def stack_params(robots, dtype=np.float32) -> KinParams:
    """The kinematic parameters of several robots stacked on a leading axis (NumPy arrays of ``dtype``)."""
    parts = [r.kin_params(dtype) for r in robots]
    return KinParams(*(np.stack(field) for field in zip(*parts)))


#: pairs per jitted call. Fixed, so every solve runs in a program of one shape: XLA's results can depend on the
#: batch shape in the last bits, and with one shape a robot's solutions do not depend on how many robots or
#: targets are solved with it (a sharded dataset equals an unsharded one bit for bit)
IK_CHUNK = 1024


def _solve_pairs(params, limits, robot_idx, targets, q0, cfg, threads=None):
    """IK for the pairs (robot_idx[b], targets[b]) from q0[b]; the float64 error of each chunk's solutions
    (``chain_frames`` on the float64 ``params[1]``, a chain per pair: the bits of ``Robot.fk``, tested), in the
    chunk's thread. params: the robots' (float32, float64) stacked parameters; limits: (home, lower, upper),
    each (R, 7). The chunks run on ``threads`` threads (None: every core); the result does not depend on it."""
    n = len(robot_idx)
    params32, params64 = params

    def chunk(start):
        take = np.arange(start, start + IK_CHUNK)
        take[take >= n] = start  # pad the last chunk with its first pair
        ri = robot_idx[take]
        home, lower, upper = (a.astype(np.float32)[ri] for a in limits)
        gathered = KinParams(*(jnp.asarray(f[ri]) for f in params32))
        out, _ = _ik_batch(gathered, jnp.asarray(targets[take], jnp.float32), jnp.asarray(q0[take], jnp.float32),
                           home, lower, upper, cfg)
        real = slice(0, min(IK_CHUNK, n - start))
        q = np.asarray(out, dtype=np.float64)[real]
        tool = chain_frames(KinParams(*(f[ri[real]] for f in params64)), q).points[..., -1, :]
        return q, np.linalg.norm(tool - targets[start:start + IK_CHUNK], axis=-1)

    if not n:
        return np.empty((0, 7)), np.empty(0)
    q, err = zip(*thread_map(chunk, range(0, n, IK_CHUNK), threads=threads))
    return np.concatenate(q), np.concatenate(err)


def solve_ik(robots, targets, *, key: jax.Array, cfg: IKConfig = IKConfig(), threads: int | None = None):
    """Joint solutions for every (robot, target) pair.

    robots: a list of R :class:`Robot`; targets (N, 3) world-frame positions in metres.
    Returns q (R, N, 7) float64 and the position error (R, N) in metres, measured in float64 (``Robot.fk``'s
    bits, a chunk at a time in the chunks' threads).
    The first attempt starts at each robot's home; only the failures are retried, from random postures drawn
    around home with ``key`` (a wider spread at each retry). ``threads``: how many cores run the jitted chunks
    (None: all); the result does not depend on it.
    """
    targets = np.asarray(targets, dtype=np.float64)
    params64 = stack_params(robots, np.float64)  # kin_params computes in float64 and casts: the same float32
    params = KinParams(*(f.astype(np.float32) for f in params64)), params64
    n_r, n_t = len(robots), len(targets)
    robot_idx = np.repeat(np.arange(n_r), n_t)
    flat_targets = np.tile(targets, (n_r, 1))
    limits = tuple(np.stack([getattr(r, f) for r in robots]) for f in ("home", "lower", "upper"))
    home, lower, upper = limits
    span = upper - lower
    q, err = _solve_pairs(params, limits, robot_idx, flat_targets, home[robot_idx], cfg, threads)
    for attempt in range(cfg.restarts):
        fail = np.flatnonzero(err > cfg.tolerance)
        if fail.size == 0:
            break
        ri = robot_idx[fail]
        u = np.empty((fail.size, 7))
        for r in np.unique(ri):  # per-robot keys: a robot's solutions do not depend on the rest of the fleet
            sub = jax.random.fold_in(jax.random.fold_in(key, robot_id(robots[r])), attempt)
            u[ri == r] = np.asarray(jax.random.uniform(sub, (n_t, 7)))[fail[ri == r] % n_t]
        spread = 0.15 + 0.15 * attempt
        start = home[ri] + spread * (u - 0.5) * span[ri]
        start = np.clip(start, lower[ri], upper[ri])
        q_new, err_new = _solve_pairs(params, limits, ri, flat_targets[fail], start, cfg, threads)
        better = err_new < err[fail]
        q[fail[better]], err[fail[better]] = q_new[better], err_new[better]
    return q.reshape(n_r, n_t, 7), err.reshape(n_r, n_t)


def inverse_kinematics(robot, targets, *, key: jax.Array, cfg: IKConfig = IKConfig()) -> np.ndarray:
    """Joint solutions (N, 7) of one robot for targets (N, 3); :class:`UnreachableError` if any is out of reach."""
    from armfleet.validate import check_array

    targets = check_array(targets, name="targets", tail=(3,)).reshape(-1, 3)
    q, err = solve_ik([robot], targets, key=key, cfg=cfg)
    worst = int(np.argmax(err[0]))
    if err[0, worst] > cfg.tolerance:
        raise UnreachableError(
            f"target {np.round(targets[worst], 4).tolist()} is out of reach of robot {robot.name!r} (closest "
            f"{err[0, worst]:.3f} m away): choose goals inside the workspace (armfleet.data.TargetConfig)"
        )
    return q[0]
