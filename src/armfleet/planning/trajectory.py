"""Time-parameterised joint paths: minimum-jerk timing along a piecewise-linear path, and their dense check.

A path is M >= 2 joint waypoints from home to the goal. With L(s) its arc length (Euclidean, joint space)
normalised to [0, 1] and the minimum-jerk profile ``sigma(t) = 10 t^3 - 15 t^4 + 6 t^5`` (zero velocity and
acceleration at both ends), the posture at normalised time t in [0, 1] is the point of the path at arc fraction
sigma(t). The trajectory is the 14 commands at t_k = k / 14, k = 1..14: the last one is the goal. The dense check
samples the same curve ``dense`` times per command interval, so what is checked is the motion a position
controller interpolating between commands executes, not only the 14 commands.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from armfleet.errors import ConfigError
from armfleet.planning.collision import JOINT_LIMITS, OK, VELOCITY_LIMIT, posture_reasons, posture_reasons_xyz
from armfleet.robots.kinematics import chain_frames, chain_points_xyz


@dataclasses.dataclass(frozen=True)
class TrajectoryConfig:
    """steps: commands per trajectory (the paper: 14); duration (s) of the motion; dense: check samples per step."""

    steps: int = 14
    duration: float = 5.0
    dense: int = 8

    def __post_init__(self):
        if self.steps < 2 or self.duration <= 0 or self.dense < 1:
            raise ConfigError(f"invalid trajectory config {self}: steps >= 2, duration > 0, dense >= 1")

    def command_times(self) -> np.ndarray:
        return np.arange(1, self.steps + 1) / self.steps

    def dense_times(self) -> np.ndarray:
        return np.linspace(0.0, 1.0, self.steps * self.dense + 1)


def min_jerk(t, xp=np):
    return t**3 * (10.0 - 15.0 * t + 6.0 * t * t)


def sample_path(waypoints, t, xp=np):
    """Postures (K, 7) at normalised times t (K,) on the path ``waypoints`` (M, 7) (module docstring)."""
    seg = xp.sqrt(xp.sum(xp.diff(waypoints, axis=0) ** 2, axis=-1))
    cum = xp.concatenate([xp.zeros(1, dtype=seg.dtype), xp.cumsum(seg)])
    total = cum[-1]
    frac = cum / xp.where(total > 0, total, 1.0)
    frac = xp.where(total > 0, frac, xp.linspace(0.0, 1.0, waypoints.shape[0]))
    s = min_jerk(xp.asarray(t, dtype=waypoints.dtype), xp)
    return xp.stack([xp.interp(s, frac, waypoints[:, j]) for j in range(waypoints.shape[1])], axis=-1)


def posture_codes(params, q, model, boxes=(), xp=np):
    """Collision reason codes (...,) of postures q (..., 7) (``collision.posture_reasons``). NumPy goes through
    the stacked frames (few calls on the RRT's small batches); JAX through the points in components, which XLA
    vectorises (``chain_points_xyz``, ``posture_reasons_xyz``): the default dataset's straight-motion check,
    compiled, 5.5-7x faster, every code of the datasets compared the same."""
    if xp is np:
        return posture_reasons(chain_frames(params, q, np).points, model, boxes, np)
    return posture_reasons_xyz(chain_points_xyz(params, q, xp), model, boxes, xp)


def straight_samples(start, goal, t, xp=np):
    """:func:`sample_path` of the two-waypoint paths ``start -> goal`` (..., 7) at normalised times t (K,),
    written out for any batch: ``start + sigma(t) (goal - start)`` (..., K, 7), in the waypoints' dtype. The
    interpolation of two waypoints is exactly this (their arc fractions are 0 and 1): in NumPy the same bits as
    sample_path's, under XLA the same to float rounding (its fused kernels round differently; tested)."""
    s = min_jerk(xp.asarray(t, dtype=start.dtype), xp)[:, None]
    return start[..., None, :] + s * (goal - start)[..., None, :]


def path_reason(dense, codes, lower, upper, velocity, cfg: TrajectoryConfig, xp=np):
    """Reason code (...,) of motions sampled at ``dense`` (..., K, 7) with their postures' collision ``codes``
    (..., K): joint limits, then speed, then the first collision along the motion. lower, upper, velocity
    (..., 7) broadcast against the motions."""
    tol = 1e-6
    lower, upper, velocity = (a[..., None, :] for a in (lower, upper, velocity))
    limits = xp.any((dense < lower - tol) | (dense > upper + tol), axis=(-1, -2))
    dt = cfg.duration / (dense.shape[-2] - 1)
    speed = xp.max(xp.abs(xp.diff(dense, axis=-2)) / dt / velocity, axis=(-1, -2))
    first = xp.take_along_axis(codes, xp.argmax(codes != OK, axis=-1)[..., None], axis=-1)[..., 0]
    return xp.where(limits, JOINT_LIMITS, xp.where(speed > 1.0, VELOCITY_LIMIT, first))


def check_path(waypoints, params, model, lower, upper, velocity, cfg: TrajectoryConfig, boxes=(), xp=np):
    """Reason code of the motion along ``waypoints`` (M, 7): limits, speed, then collisions on dense samples."""
    dense = sample_path(waypoints, cfg.dense_times(), xp)
    return path_reason(dense, posture_codes(params, dense, model, boxes, xp), lower, upper, velocity, cfg, xp)


def straight_commands(start, goal, cfg: TrajectoryConfig) -> np.ndarray:
    """:func:`commands` of the two-waypoint paths ``start -> goal`` (..., 7), vectorised: (..., steps, 7)."""
    s = min_jerk(cfg.command_times())[:, None]
    return start[..., None, :] + s * (goal - start)[..., None, :]


def commands(waypoints, cfg: TrajectoryConfig, xp=np):
    """The ``cfg.steps`` joint-position commands (steps, 7) along ``waypoints``."""
    return sample_path(waypoints, cfg.command_times(), xp)


__all__ = ["TrajectoryConfig", "check_commands", "check_path", "commands", "min_jerk", "path_reason",
           "posture_codes", "sample_path", "straight_commands", "straight_samples"]


def check_commands(robot, commands_q, model, *, duration: float, dense: int = 8, boxes=()) -> str | None:
    """Why the executed motion home -> ``commands_q`` (steps, 7) is invalid, or None.

    The commands are sent at equal intervals over ``duration`` seconds and a position controller moves
    linearly between them: positions must stay within limits, speeds (|dq| / dt) within the velocity limits,
    and the interpolated postures (``dense`` per interval) free of table, self and obstacle collisions.
    """
    from armfleet.planning.collision import REASONS

    path = np.concatenate([robot.home[None], commands_q])
    dt = duration / (len(path) - 1)
    if np.any(commands_q < robot.lower - 1e-9) or np.any(commands_q > robot.upper + 1e-9):
        step, joint = np.argwhere((commands_q < robot.lower - 1e-9) | (commands_q > robot.upper + 1e-9))[0]
        return f"joint {joint + 1} leaves its limits at command {step + 1}"
    speed = np.abs(np.diff(path, axis=0)) / dt / robot.velocity
    if speed.max() > 1.0:
        step, joint = np.unravel_index(np.argmax(speed), speed.shape)
        return (f"joint {joint + 1} would move at {speed.max():.2f}x its velocity limit before command {step + 1}"
                f" (give a longer --duration)")
    u = np.linspace(0.0, 1.0, dense, endpoint=False)[1:]
    samples = np.concatenate([path[:-1, None] + u[:, None] * np.diff(path, axis=0)[:, None], path[1:, None]],
                             axis=1).reshape(-1, 7)
    from armfleet.planning.collision import OK, posture_reasons
    from armfleet.robots.kinematics import chain_frames

    codes = posture_reasons(chain_frames(robot.kin_params(), samples).points, model, boxes, np)
    if np.any(codes != OK):
        return REASONS[int(codes[np.argmax(codes != OK)])].replace("_", " ")
    return None
