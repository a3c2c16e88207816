"""The one rollout of a reaching policy, below everything that trains, measures or executes one.

    goal (m) -> features -> alpha = pi(goal) -> tau = decode(theta, alpha) (98, normalised)
             -> commands q = denormalize(tau) (14, 7) rad -> executed = clip(q, lower, upper)
             -> tool point FK(executed[-1]) (m) -> error ||FK - goal|| (m)

"Executed" is what the robot's position controller does with a command beyond a joint limit: it stops at the
limit. The reward of EM (:mod:`armfleet.policy.train`, JAX, float32), the reaching errors of
every evaluation (:mod:`armfleet.eval`, NumPy, float64) and the probes of adaptation (:mod:`armfleet.policy.adapted`)
all go through the functions here, so the quantity they measure is one. ``armfleet act`` checks the same commands
before it writes them (it refuses, or with ``--clip`` clips and marks, a command beyond a limit).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from armfleet.models.decoder import decode
from armfleet.models.normalize import denormalize, scales
from armfleet.robots.kinematics import KinParams, tool_points


def features(goal, center, half):
    """Goal positions (..., 3) m -> normalised goal features (..., 3), about [-1, 1] inside the workspace box of
    ``center`` (3,) and half extents ``half`` (3,). Works on NumPy and JAX arrays."""
    return (goal - center) / half


def box_features(goals, box) -> jnp.ndarray:
    """:func:`features` of goals (..., 3) m for ``box`` = (center, half_extents), as float32 JAX arrays."""
    center, half = (jnp.asarray(b, jnp.float32) for b in box)
    return features(jnp.asarray(goals, jnp.float32), center, half)


def executed_commands(robot, trajectories_norm) -> np.ndarray:
    """Normalised trajectories (..., 98) -> the joint positions (..., 14, 7) rad that ``robot`` executes: the
    commands clipped to its position limits. Float64."""
    q = denormalize(robot, np.asarray(trajectories_norm, dtype=np.float64))
    return np.clip(q, robot.lower, robot.upper)


def executed_ends(robot, trajectories_norm) -> np.ndarray:
    """Tool positions (..., 3) m at the last executed command of normalised trajectories (..., 98) on ``robot``
    (:func:`executed_commands`). Float64 FK."""
    return robot.fk(executed_commands(robot, trajectories_norm)[..., -1, :])


def reaching_errors(robot, trajectories_norm, goals) -> np.ndarray:
    """Distances (m) from ``goals`` (G, 3) of the tool at the last executed command of normalised trajectories
    (..., G, 98) on ``robot`` (:func:`executed_ends`)."""
    return np.linalg.norm(executed_ends(robot, trajectories_norm) - np.asarray(goals), axis=-1)


def jax_executor(robot):
    """The JAX form of :func:`executed_ends` through a decoder: ``execute(phi (938,), alpha (..., 6)) -> tool
    positions (..., 3)`` m, float32, for use inside jitted code (EM's reward)."""
    from armfleet.robots.ik import stack_params

    params = KinParams(*(jnp.asarray(f[0]) for f in stack_params([robot])))
    home, half = (jnp.asarray(a, jnp.float32) for a in scales(robot))
    lower, upper = (jnp.asarray(a, jnp.float32) for a in (robot.lower, robot.upper))

    def execute(phi, alpha):
        last = decode(phi, alpha).reshape(alpha.shape[:-1] + (14, 7))[..., -1, :] * half + home
        return tool_points(params, jnp.clip(last, lower, upper))

    return execute


__all__ = ["box_features", "executed_commands", "executed_ends", "features", "jax_executor", "reaching_errors"]
