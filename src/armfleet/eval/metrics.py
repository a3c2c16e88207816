"""Reaching errors of adapted policies and their 95% confidence intervals."""

from __future__ import annotations

import math

import numpy as np
from scipy import stats

from armfleet.meta.methods import predict_many
from armfleet.models.normalize import denormalize


def mean_ci95(values) -> tuple[float, float, float]:
    """Mean and the 95% confidence interval of the mean (Student's t) of ``values``; a single value (MAML's one
    solution, an oracle) has an interval of zero width."""
    x = np.asarray(values, dtype=np.float64).ravel()
    m = float(x.mean())
    if x.size < 2 or np.all(x == x[0]):
        return m, m, m
    t = float(stats.t.ppf(0.975, x.size - 1))
    half = t * float(x.std(ddof=1)) / math.sqrt(x.size)
    return m, m - half, m + half


def reaching_errors(robot, trajectories_norm, goals) -> np.ndarray:
    """Distances (m) from ``goals`` (G, 3) of the tool at the last command of normalised trajectories
    (..., G, 98), executed on ``robot`` (commands clipped to its joint limits, as its position controller does).
    Float64 forward kinematics."""
    q = denormalize(robot, np.asarray(trajectories_norm, dtype=np.float64))[..., -1, :]
    q = np.clip(q, robot.lower, robot.upper)
    return np.linalg.norm(robot.fk(q) - np.asarray(goals), axis=-1)


__all__ = ["mean_ci95", "predict_many", "reaching_errors"]
