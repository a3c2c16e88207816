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


def _dot(u, v):
    """u . v of two 3-vectors given as their components [x, y, z] (arrays of any one shape)."""
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


def _components(x):
    return [x[..., k] for k in range(3)]


def _segment_distance_xyz(p1, q1, p2, q2, xp):
    """:func:`segment_distance` on points given as components [x, y, z] (each (...,)).

    Component arrays instead of (..., 3) ones: every operation is then elementwise over the batch, which XLA's
    CPU backend vectorises (a reduction over a trailing axis of 3 it does not): the fleet's straight-motion
    check runs 13x faster, the same reason codes (measured on the default dataset)."""
    d1 = [q - p for p, q in zip(p1, q1)]
    d2 = [q - p for p, q in zip(p2, q2)]
    r = [u - v for u, v in zip(p1, p2)]
    a, e, f, c, b = _dot(d1, d1), _dot(d2, d2), _dot(d2, r), _dot(d1, r), _dot(d1, d2)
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
    diff = [(u + du * s) - (v + dv * t) for u, du, v, dv in zip(p1, d1, p2, d2)]
    return xp.sqrt(_dot(diff, diff))


def segment_distance(p1, q1, p2, q2, xp=jnp):
    """Distance between segments [p1, q1] and [p2, q2] (..., 3), after Ericson, Real-Time Collision Detection."""
    return _segment_distance_xyz(*(_components(x) for x in (p1, q1, p2, q2)), xp)


def _take(components, index):
    """The capsules ``index`` (P,) of each component (..., 8): 3 x (..., P)."""
    return [x[..., index] for x in components]


def _pair_index():
    i, j = np.triu_indices(N_SEGMENTS, k=2)  # neighbours share a joint and always touch
    return i, j


def posture_reasons(points, model: CollisionModel, boxes=(), xp=jnp):
    """Collision reason code (..., ) for joint-position sets ``points`` (..., 9, 3): OK, TABLE, SELF or OBSTACLE."""
    xyz = _components(points)  # 3 x (..., 9)
    a, b = [x[..., :-1] for x in xyz], [x[..., 1:] for x in xyz]  # the capsules' ends, 3 x (..., 8)
    r = model.radius
    low = xp.minimum(a[2], b[2]) - r
    table = xp.any((low < TABLE_Z) & model.check_table, axis=-1)
    i, j = _pair_index()
    dist = _segment_distance_xyz(_take(a, i), _take(b, i), _take(a, j), _take(b, j), xp)
    self_hit = xp.any((dist < 2 * r) & model.check_pairs[..., i, j], axis=-1)
    obstacle = xp.zeros(table.shape, dtype=bool)
    if boxes:
        a, b = points[..., :-1, :], points[..., 1:, :]
        u = xp.linspace(0.0, 1.0, 9)
        samples = a[..., None, :] + (b - a)[..., None, :] * u[:, None]  # (..., 8, 9, 3)
        for box in boxes:
            c, h = xp.asarray(box.center), xp.asarray(box.half_extents)
            outside = xp.maximum(xp.abs(samples - c) - h, 0.0)
            near = xp.sqrt(xp.sum(outside * outside, -1)) < r
            obstacle = obstacle | xp.any(near, axis=(-1, -2))
    return xp.where(table, TABLE, xp.where(self_hit, SELF, xp.where(obstacle, OBSTACLE, OK)))


def posture_reasons_xyz(points, model: CollisionModel, boxes=(), xp=jnp):
    """:func:`posture_reasons` of postures given as their 9 points in components (``chain_points_xyz``: a list
    of 9 ``[x, y, z]``, each of the batch shape): the same rules and arithmetic, one capsule (pair) at a time,
    so under jit every operation is elementwise over the batch (gathering capsule pairs from stacked points is
    not). For XLA; NumPy on small batches is faster with the stacked form's fewer calls."""
    r = model.radius
    table, self_hit, obstacle = False, False, False
    for k in range(N_SEGMENTS):
        table = table | ((xp.minimum(points[k][2], points[k + 1][2]) - r < TABLE_Z) & model.check_table[..., k])
    for i, j in zip(*_pair_index()):
        dist = _segment_distance_xyz(points[i], points[i + 1], points[j], points[j + 1], xp)
        self_hit = self_hit | ((dist < 2 * r) & model.check_pairs[..., i, j])
    u = xp.linspace(0.0, 1.0, 9)  # 9 samples along each capsule's axis, on a trailing axis (one box test each)
    for box in boxes:
        for k in range(N_SEGMENTS):
            out = [xp.maximum(xp.abs((a[..., None] + (b - a)[..., None] * u) - c) - h, 0.0)
                   for a, b, c, h in zip(points[k], points[k + 1], box.center, box.half_extents)]
            obstacle = obstacle | xp.any(xp.sqrt(_dot(out, out)) < r[..., None], axis=-1)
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
