"""Reaching errors of adapted policies and their 95% confidence intervals."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from armfleet.models.normalize import denormalize

# two-sided 95% quantiles of Student's t for 1..30 degrees of freedom
_T975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145, 2.131,
         2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042)


def mean_ci95(values) -> tuple[float, float, float]:
    """Mean and the 95% confidence interval of the mean (Student's t) of ``values``; a single value (MAML's one
    solution, an oracle) has an interval of zero width."""
    x = np.asarray(values, dtype=np.float64).ravel()
    m = float(x.mean())
    if x.size < 2 or np.all(x == x[0]):
        return m, m, m
    t = _T975[x.size - 2] if x.size - 1 <= len(_T975) else 1.960
    half = t * float(x.std(ddof=1)) / math.sqrt(x.size)
    return m, m - half, m + half


def reaching_errors(robot, trajectories_norm, goals) -> np.ndarray:
    """Distances (m) from ``goals`` (G, 3) of the tool at the last command of normalised trajectories
    (..., G, 98), executed on ``robot`` (commands clipped to its joint limits, as its position controller does).
    Float64 forward kinematics."""
    q = denormalize(robot, np.asarray(trajectories_norm, dtype=np.float64))[..., -1, :]
    q = np.clip(q, robot.lower, robot.upper)
    return np.linalg.norm(robot.fk(q) - np.asarray(goals), axis=-1)


def predict_many(params, states, alpha, method_cfg):
    """Normalised trajectories (S, G, 98) of S adapted states for latents alpha (G, 6)."""
    from armfleet.meta.methods import predict

    return np.asarray(jax.vmap(lambda s: predict(params, s, jnp.asarray(alpha, jnp.float32), method_cfg))(states))
