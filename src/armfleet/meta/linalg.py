"""Small symmetric positive-definite solves (the 9 x 9 systems of blr) in plain XLA operations.

jaxlib's batched LAPACK calls (``jnp.linalg.solve``, ``cholesky``) run their batch on a thread pool of their own;
inside the vmapped meta-training step (runs x tasks) that pool was measured to deadlock on this machine (every
thread waiting in ``jax::ParallelBatchMap``, 0% CPU, twice in two runs). These loops of n matrix-vector steps
are unrolled at trace time, batch like any other operation and differentiate like any other.
"""

from __future__ import annotations

import jax.numpy as jnp


def cholesky(a):
    """Lower-triangular L (..., n, n) with L L^T = a for symmetric positive-definite a (..., n, n)."""
    n = a.shape[-1]
    lower = jnp.zeros_like(a)
    rows = jnp.arange(n)
    for j in range(n):
        # column j: v_i = a_ij - sum_{k<j} L_ik L_jk (L's columns >= j are still zero)
        v = a[..., :, j] - jnp.einsum("...ik,...k->...i", lower, lower[..., j, :])
        d = jnp.sqrt(v[..., j])
        col = jnp.where(rows >= j, v / d[..., None], 0.0)
        lower = lower.at[..., :, j].set(col)
    return lower


def solve_lower(lower, b):
    """x with L x = b: L (..., n, n) lower triangular, b (..., n, m)."""
    n = lower.shape[-1]
    x = jnp.zeros_like(b)
    for i in range(n):
        xi = (b[..., i, :] - jnp.einsum("...k,...km->...m", lower[..., i, :], x)) / lower[..., i, i, None]
        x = x.at[..., i, :].set(xi)
    return x


def solve_upper(upper, b):
    """x with U x = b: U (..., n, n) upper triangular, b (..., n, m)."""
    n = upper.shape[-1]
    x = jnp.zeros_like(b)
    for i in reversed(range(n)):
        xi = (b[..., i, :] - jnp.einsum("...k,...km->...m", upper[..., i, :], x)) / upper[..., i, i, None]
        x = x.at[..., i, :].set(xi)
    return x


def spd_solve(a, b):
    """x with a x = b for symmetric positive-definite a (..., n, n), b (..., n, m), by Cholesky."""
    lower = cholesky(a)
    return solve_upper(jnp.swapaxes(lower, -1, -2), solve_lower(lower, b))
