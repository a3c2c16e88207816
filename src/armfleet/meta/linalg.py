"""Small symmetric positive-definite solves (blr's posterior systems: K x K for its mean, 9 x 9 for its draws and
variances; its task-space step's 63 x 63 one) in plain XLA operations.

jaxlib's batched LAPACK calls (``jnp.linalg.solve``, ``cholesky``) run their batch on a thread pool of their own;
inside the vmapped meta-training step (runs x tasks) that pool was measured to deadlock on this machine (every
thread waiting in ``jax::ParallelBatchMap``, 0% CPU, twice in two runs). So the Cholesky factorisation and the
triangular solves are loops of n matrix-vector steps that batch and differentiate like any other operation.

Each is one ``fori_loop`` over its n steps: one compiled step. These loops were first unrolled at trace time (n
copies of the step), and blr's programs were then the costliest of the test suite to compile
(``python benchmarks/suite_compile.py``: the task-space step 75.6 s of CPU in 4 programs, blr's calibration
36.9 s in 2). The loop form computes the same sums; alone it gives the unrolled form's bits, but inside a
batched or looped program XLA may add the unrolled form's products in another order, so blr's results moved
by float rounding (measured against the unrolled form: the shipped paper-b-blr's adapted decoders and planned
commands by at most 8e-7, a tiny calibration's log noise scales by at most 5e-7, its log ratio not at all).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def _row(x, i, axis):
    return jax.lax.dynamic_index_in_dim(x, i, axis=axis, keepdims=False)


def cholesky(a):
    """Lower-triangular L (..., n, n) with L L^T = a for symmetric positive-definite a (..., n, n)."""
    n = a.shape[-1]
    rows = jnp.arange(n)

    def column(j, lower):
        # column j: v_i = a_ij - sum_{k<j} L_ik L_jk (L's columns >= j are still zero)
        v = _row(a, j, -1) - jnp.einsum("...ik,...k->...i", lower, _row(lower, j, -2))
        d = jnp.sqrt(_row(v, j, -1))
        col = jnp.where(rows >= j, v / d[..., None], 0.0)
        return jax.lax.dynamic_update_index_in_dim(lower, col, j, axis=-1)

    return jax.lax.fori_loop(0, n, column, jnp.zeros_like(a))


def _substitute(tri, b, *, backward: bool):
    """x with T x = b by substitution, row by row: forward (T lower triangular) or backward (upper)."""
    n = tri.shape[-1]

    def row(t, x):
        i = n - 1 - t if backward else t
        t_i = _row(tri, i, -2)  # (..., n); x's rows not yet solved are still zero
        xi = (_row(b, i, -2) - jnp.einsum("...k,...km->...m", t_i, x)) / _row(t_i, i, -1)[..., None]
        return jax.lax.dynamic_update_index_in_dim(x, xi, i, axis=-2)

    return jax.lax.fori_loop(0, n, row, jnp.zeros_like(b))


def solve_lower(lower, b):
    """x with L x = b: L (..., n, n) lower triangular, b (..., n, m)."""
    return _substitute(lower, b, backward=False)


def solve_upper(upper, b):
    """x with U x = b: U (..., n, n) upper triangular, b (..., n, m)."""
    return _substitute(upper, b, backward=True)


def spd_solve(a, b):
    """x with a x = b for symmetric positive-definite a (..., n, n), b (..., n, m), by Cholesky."""
    lower = cholesky(a)
    return solve_upper(jnp.swapaxes(lower, -1, -2), solve_lower(lower, b))
