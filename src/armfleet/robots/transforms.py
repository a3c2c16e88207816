"""Rigid transforms used by the kinematics, written once for NumPy and JAX (``xp`` is either module)."""

from __future__ import annotations

import numpy as np


def rpy_matrix(rpy, xp=np):
    """URDF roll-pitch-yaw (fixed axes X, Y, Z): ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``. rpy: (..., 3)."""
    r, p, y = rpy[..., 0], rpy[..., 1], rpy[..., 2]
    cr, sr, cp, sp, cy, sy = xp.cos(r), xp.sin(r), xp.cos(p), xp.sin(p), xp.cos(y), xp.sin(y)
    rows = [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
    return xp.stack([xp.stack(row, axis=-1) for row in rows], axis=-2)


def matrix_rpy(m: np.ndarray) -> np.ndarray:
    """Inverse of :func:`rpy_matrix` for one 3x3 rotation (pitch in [-pi/2, pi/2])."""
    m = np.asarray(m, dtype=np.float64)
    pitch = np.arcsin(np.clip(-m[2, 0], -1.0, 1.0))
    if abs(np.cos(pitch)) > 1e-9:
        roll = np.arctan2(m[2, 1], m[2, 2])
        yaw = np.arctan2(m[1, 0], m[0, 0])
    else:  # gimbal lock: put everything in yaw
        roll = 0.0
        yaw = np.arctan2(-m[0, 1], m[1, 1])
    return np.array([roll, pitch, yaw])


def rotation_entries(axis, c, s) -> list[list]:
    """The entries [[r00, r01, r02], ...] of the rotation about the unit ``axis`` (..., 3) by the angle whose
    cosine and sine are ``c`` and ``s`` (...,) (Rodrigues), each of the broadcast batch shape."""
    x, y, z = axis[..., 0], axis[..., 1], axis[..., 2]
    t = 1.0 - c
    return [
        [c + x * x * t, x * y * t - z * s, x * z * t + y * s],
        [y * x * t + z * s, c + y * y * t, y * z * t - x * s],
        [z * x * t - y * s, z * y * t + x * s, c + z * z * t],
    ]


def axis_angle_matrix(axis, angle, xp=np):
    """Rotation by ``angle`` (...,) about the unit ``axis`` (..., 3) (Rodrigues): (..., 3, 3)."""
    rows = rotation_entries(axis, xp.cos(angle), xp.sin(angle))
    return xp.stack([xp.stack(row, axis=-1) for row in rows], axis=-2)


def homogeneous(xyz, rpy) -> np.ndarray:
    """4x4 transform Trans(xyz) @ RPY(rpy) in float64."""
    t = np.eye(4)
    t[:3, :3] = rpy_matrix(np.asarray(rpy, dtype=np.float64))
    t[:3, 3] = np.asarray(xyz, dtype=np.float64)
    return t
