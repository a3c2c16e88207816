"""Forward kinematics and the positional Jacobian of a 7-joint serial chain, for NumPy (float64) and JAX.

A chain is a :class:`KinParams` pytree. With ``B`` the base pose, ``O_i = Trans(t_i) RPY(r_i)`` the origin of
joint ``i`` (fixed joints folded in), ``a_i`` its unit axis and ``O_tip`` the tip transform, the tool pose is

    T(q) = B  O_1 Rot(a_1, q_1)  O_2 Rot(a_2, q_2) ... O_7 Rot(a_7, q_7)  O_tip.

The same code runs on ``numpy`` (``xp=np``, float64, the public :meth:`Robot.fk`) and on ``jax.numpy`` (jit,
vmap; float32 by default), so there is one implementation of the maths.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from armfleet.robots.transforms import axis_angle_matrix, rotation_entries

N_JOINTS = 7


class KinParams(NamedTuple):
    """Kinematic parameters of one robot (or a stack of robots with a leading axis R).

    base_rot (3, 3), base_pos (3,): base pose in the world; origin_rot (8, 3, 3), origin_pos (8, 3): the 7 joint
    origins then the tip transform, each relative to the previous joint frame; axes (7, 3): unit joint axes.
    """

    base_rot: Float[Array, "... 3 3"]
    base_pos: Float[Array, "... 3"]
    origin_rot: Float[Array, "... 8 3 3"]
    origin_pos: Float[Array, "... 8 3"]
    axes: Float[Array, "... 7 3"]


class Frames(NamedTuple):
    """Output of :func:`chain_frames` for joint values q of shape (..., 7).

    points (..., 9, 3): the base origin, the 7 joint origins, the tool point (world frame, metres);
    axes (..., 7, 3): the joint axes in the world frame; tip_rot (..., 3, 3): the tool orientation.
    """

    points: np.ndarray
    axes: np.ndarray
    tip_rot: np.ndarray


def _apply(rot, vec, xp):
    return xp.einsum("...ij,...j->...i", rot, vec)


def chain_frames(params: KinParams, q, xp=np) -> Frames:
    """World-frame points and axes of the chain at joint values ``q`` (..., 7). ``params`` is one chain, or
    chains with batch axes that broadcast against q's (a chain per posture: ``solve_ik``'s float64 errors, the
    same bits as one chain at a time)."""
    batch = q.shape[:-1]
    rot = xp.broadcast_to(params.base_rot, batch + (3, 3))
    pos = xp.broadcast_to(params.base_pos, batch + (3,))
    points, axes = [pos], []
    for i in range(N_JOINTS):
        pos = pos + _apply(rot, params.origin_pos[..., i, :], xp)
        rot = rot @ params.origin_rot[..., i, :, :]
        points.append(pos)
        axes.append(_apply(rot, params.axes[..., i, :], xp))
        rot = rot @ axis_angle_matrix(params.axes[..., i, :], q[..., i], xp)
    pos = pos + _apply(rot, params.origin_pos[..., N_JOINTS, :], xp)
    rot = rot @ params.origin_rot[..., N_JOINTS, :, :]
    points.append(pos)
    return Frames(xp.stack(points, axis=-2), xp.stack(axes, axis=-2), rot)


def _matmul3(a, b):
    """a @ b for 3x3 matrices given as nested lists of their entries (arrays of any one broadcast shape)."""
    return [[a[r][0] * b[0][c] + a[r][1] * b[1][c] + a[r][2] * b[2][c] for c in range(3)] for r in range(3)]


def _matvec3(a, v):
    return [a[r][0] * v[0] + a[r][1] * v[1] + a[r][2] * v[2] for r in range(3)]


def _entries(m):
    """The entries of (..., 3, 3) matrices as a nested list [[m00, m01, m02], ...], each (...,)."""
    return [[m[..., r, c] for c in range(3)] for r in range(3)]


def chain_points_xyz(params: KinParams, q, xp=jnp) -> list[list]:
    """The points of :func:`chain_frames` (base origin, 7 joint origins, tool point) in components: a list of 9
    points, each ``[x, y, z]`` with arrays of the batch shape of ``q`` (..., 7) (a point that does not depend on
    q keeps the parameters' shape). The same product as chain_frames with each 3x3 product written out, so
    under jit every operation is elementwise over the batch, which XLA's CPU backend vectorises (the batched
    3 x 3 dots and the stacked (..., 9, 3) output of chain_frames it does not): a chunk of the default dataset's
    straight-motion check (16 robots x 200 goals x 113 samples) runs in 0.025 s instead of 0.35 s. Equal to
    chain_frames' points to float rounding (tested), not bit for bit.

    Measured on that chunk: the cosines and sines of all joints taken at once compile in 2.2 s where one call
    per joint took 3.5 s; each joint's position and rotation pass an ``optimization_barrier`` under JAX, without
    which XLA fuses the chain into the consumer of every point and recomputes it there (0.038 s a chunk).
    """
    cos, sin = xp.cos(q), xp.sin(q)
    rot = _entries(params.base_rot)
    pos = [params.base_pos[..., k] for k in range(3)]
    points = [pos]
    for i in range(N_JOINTS):
        pos = [p + d for p, d in zip(pos, _matvec3(rot, [params.origin_pos[..., i, k] for k in range(3)]))]
        rot = _matmul3(rot, _entries(params.origin_rot[..., i, :, :]))
        points.append(pos)
        rot = _matmul3(rot, rotation_entries(params.axes[..., i, :], cos[..., i], sin[..., i]))
        if xp is not np:
            pos, rot = jax.lax.optimization_barrier((pos, rot))
    pos = [p + d for p, d in zip(pos, _matvec3(rot, [params.origin_pos[..., N_JOINTS, k] for k in range(3)]))]
    points.append(pos)
    return points


def jacobian_from_frames(frames: Frames, xp=np):
    """Positional Jacobian d tool / d q (..., 3, 7): column i is ``a_i x (p_tool - p_i)`` (revolute joints)."""
    lever = frames.points[..., -1:, :] - frames.points[..., 1:-1, :]
    return xp.swapaxes(xp.cross(frames.axes, lever), -1, -2)


def tool_points(params: KinParams, q: Float[Array, "... 7"], xp=jnp) -> Float[Array, "... 3"]:
    """Tool-point positions (..., 3) (metres) of one chain at joint values q (..., 7); jit- and vmap-able.

    The point only, so the product of the module docstring is applied to the tip's origin from the inside out,
    every factor acting on a vector instead of composing rotation matrices:

        v_8 = t_tip,   v_i = t_i + R_i Rot(a_i, q_i) v_{i+1}   (i = 7 .. 1),   p = b + B v_1

    with ``Rot(a, q) v = v cos q + (a x v) sin q + a (a . v)(1 - cos q)`` (Rodrigues). The same point as
    :func:`chain_frames` (to rounding); about twice as fast to differentiate, which matters in the task-space
    term of meta-training and in EM's reward, where it runs every step.
    """
    v = xp.broadcast_to(params.origin_pos[N_JOINTS], q.shape[:-1] + (3,))
    for i in reversed(range(N_JOINTS)):
        a = params.axes[i]
        c, s = xp.cos(q[..., i])[..., None], xp.sin(q[..., i])[..., None]
        v = v * c + xp.cross(a, v) * s + a * xp.sum(a * v, axis=-1, keepdims=True) * (1.0 - c)
        v = params.origin_pos[i] + _apply(params.origin_rot[i], v, xp)
    return params.base_pos + _apply(params.base_rot, v, xp)


#: jitted batched FK: ``fk_jit(params, q)`` with q (N, 7) -> (N, 3)
fk_jit = jax.jit(tool_points)
