"""Capsule collision model: the table, the arm's own links, and optional box obstacles.

The arm is 8 capsules of radius ``Robot.link_radius`` between consecutive points of ``Robot.joint_positions``
(base origin, 7 joint origins, tool point). A posture collides with

* the table when a capsule reaches below z = 0 (the table top);
* itself when two capsules that are not neighbours in the chain come closer than two radii;
* a box obstacle (axis-aligned: centre and half extents) when a capsule's axis comes within a radius of it.

As in MoveIt's allowed-collision matrix, pairs (and table contacts) already in contact at the home posture are
part of the robot's build (a shoulder block, the base on the table) and are not checked.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from armfleet.errors import ConfigError

N_SEGMENTS = 8
TABLE_Z = 0.0

#: reason codes of an invalid posture or trajectory (stored in datasets; 0 = valid)
REASONS = ("ok", "ik_failed", "joint_limits", "velocity_limit", "table_collision", "self_collision",
           "obstacle_collision", "planning_failed")
OK, IK_FAILED, JOINT_LIMITS, VELOCITY_LIMIT, TABLE, SELF, OBSTACLE, PLANNING_FAILED = range(len(REASONS))


@dataclasses.dataclass(frozen=True)
class Box:
    """An axis-aligned box obstacle in the world frame (metres)."""

    center: tuple[float, float, float]
    half_extents: tuple[float, float, float]

    def __post_init__(self):
        if len(self.center) != 3 or len(self.half_extents) != 3 or min(self.half_extents) <= 0:
            raise ConfigError(f"a box needs a 3-D centre and 3 positive half extents, got {self}")


class CollisionModel(NamedTuple):
    """Arrays of the capsule model of one robot (or stacked over robots).

    radius (): capsule radius; check_table (8,): which capsules are checked against the table;
    check_pairs (8, 8): which capsule pairs are checked (upper triangle).
    """

    radius: np.ndarray
    check_table: np.ndarray
    check_pairs: np.ndarray


def segment_distance(p1, q1, p2, q2, xp=jnp):
    """Distance between segments [p1, q1] and [p2, q2] (..., 3), after Ericson, Real-Time Collision Detection."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a = xp.sum(d1 * d1, -1)
    e = xp.sum(d2 * d2, -1)
    f = xp.sum(d2 * r, -1)
    c = xp.sum(d1 * r, -1)
    b = xp.sum(d1 * d2, -1)
    eps = 1e-12
    denom = a * e - b * b
    s = xp.where(denom > eps, xp.clip((b * f - c * e) / xp.maximum(denom, eps), 0.0, 1.0), 0.0)
    s = xp.where(a > eps, s, 0.0)
    t = xp.where(e > eps, (b * s + f) / xp.maximum(e, eps), 0.0)
    # clamp t and recompute s where t left [0, 1]
    s_t0 = xp.where(a > eps, xp.clip(-c / xp.maximum(a, eps), 0.0, 1.0), 0.0)
    s_t1 = xp.where(a > eps, xp.clip((b - c) / xp.maximum(a, eps), 0.0, 1.0), 0.0)
    s = xp.where(t < 0.0, s_t0, xp.where(t > 1.0, s_t1, s))
    t = xp.clip(t, 0.0, 1.0)
    diff = (p1 + d1 * s[..., None]) - (p2 + d2 * t[..., None])
    return xp.sqrt(xp.sum(diff * diff, -1))


def _pair_index():
    i, j = np.triu_indices(N_SEGMENTS, k=2)  # neighbours share a joint and always touch
    return i, j


def posture_reasons(points, model: CollisionModel, boxes=(), xp=jnp):
    """Collision reason code (..., ) for joint-position sets ``points`` (..., 9, 3): OK, TABLE, SELF or OBSTACLE."""
    a, b = points[..., :-1, :], points[..., 1:, :]
    r = model.radius
    low = xp.minimum(a[..., 2], b[..., 2]) - r
    table = xp.any((low < TABLE_Z) & model.check_table, axis=-1)
    i, j = _pair_index()
    dist = segment_distance(a[..., i, :], b[..., i, :], a[..., j, :], b[..., j, :], xp)
    self_hit = xp.any((dist < 2 * r) & model.check_pairs[..., i, j], axis=-1)
    obstacle = xp.zeros(table.shape, dtype=bool)
    if boxes:
        u = xp.linspace(0.0, 1.0, 9)
        samples = a[..., None, :] + (b - a)[..., None, :] * u[:, None]  # (..., 8, 9, 3)
        for box in boxes:
            c, h = xp.asarray(box.center), xp.asarray(box.half_extents)
            outside = xp.maximum(xp.abs(samples - c) - h, 0.0)
            near = xp.sqrt(xp.sum(outside * outside, -1)) < r
            obstacle = obstacle | xp.any(near, axis=(-1, -2))
    return xp.where(table, TABLE, xp.where(self_hit, SELF, xp.where(obstacle, OBSTACLE, OK)))


def collision_model(robot) -> CollisionModel:
    """The capsule model of ``robot``, with contacts present at home allowed (see the module docstring)."""
    points = robot.joint_positions(robot.home)
    a, b = points[:-1], points[1:]
    r = float(robot.link_radius)
    check_table = ~(np.minimum(a[:, 2], b[:, 2]) - r < TABLE_Z)
    pairs = np.zeros((N_SEGMENTS, N_SEGMENTS), dtype=bool)
    i, j = _pair_index()
    dist = segment_distance(a[i], b[i], a[j], b[j], np)
    pairs[i, j] = dist >= 2 * r
    return CollisionModel(np.float64(r), check_table, pairs)


def stack_models(models) -> CollisionModel:
    return CollisionModel(*(np.stack(f) for f in zip(*models)))
