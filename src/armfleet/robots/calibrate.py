"""When the robot description is wrong: the tool-point offset that best explains measured end positions.

A longer or shorter gripper moves the tool point by a fixed vector ``d`` in the tool frame. With ``R_k`` the
tool orientation and ``p_k`` the described tool point at the end of demonstration k, the real tool point is
``p_k + R_k d``; given measured end positions ``m_k``, the least-squares offset is

    d* = argmin_d sum_k ||p_k + R_k d - m_k||^2 = (1/K) sum_k R_k^T (m_k - p_k)

(each ``R_k`` is orthonormal, so the normal equations are ``K d = sum_k R_k^T (m_k - p_k)``). What ``d*`` leaves
unexplained (a link of another length, a wrong base pose) is the residual.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from armfleet.robots.kinematics import chain_frames
from armfleet.robots.transforms import rpy_matrix


@dataclasses.dataclass(frozen=True, eq=False)
class ToolCalibration:
    """offset (3,) m in the tool frame; robot: the description with its tool point moved by ``offset``;
    before (K,), after (K,): distances (m) of the measured end positions from the described and the calibrated
    FK."""

    offset: np.ndarray
    robot: object
    before: np.ndarray
    after: np.ndarray


def calibrate_tool(robot, q, measured) -> ToolCalibration:
    """The tool offset explaining measured end positions (K, 3) m of joint values q (K, 7) rad (module doc)."""
    q = np.asarray(q, np.float64)
    measured = np.asarray(measured, np.float64)
    frames = chain_frames(robot.kin_params(), q)
    described = frames.points[:, -1]
    offset = np.einsum("kji,kj->i", frames.tip_rot, measured - described) / len(q)
    calibrated = robot.replace(tip_xyz=robot.tip_xyz + rpy_matrix(robot.tip_rpy) @ offset)
    after = np.linalg.norm(calibrated.fk(q) - measured, axis=-1)
    return ToolCalibration(offset, calibrated, np.linalg.norm(described - measured, axis=-1), after)


@dataclasses.dataclass(frozen=True, eq=False)
class ScaleCalibration:
    """factors (8,): the scales of the 7 joint-origin translations and the tip offset relative to the description;
    robot: the description scaled by them; before (K,), after (K,): distances (m) of the measured end positions
    from the described and the calibrated FK."""

    factors: np.ndarray
    robot: object
    before: np.ndarray
    after: np.ndarray


def calibrate_scales(robot, q, measured, *, ridge: float = 1e-4) -> ScaleCalibration:
    """Link-scale factors of ``robot`` that best explain measured end positions (K, 3) m at joints q (K, 7) rad.

    Scaling translation i by s_i leaves every rotation unchanged, so the tool point is linear in s:
    ``p(q) = b + sum_i s_i R_i(q) t_i = b + A(q) s``, where column i of A is the i-th segment of the described
    chain (``points[i + 1] - points[i]``). With a ridge toward the description (s = 1) for the directions the
    demonstrations do not determine (K end positions give 3K equations for 8 factors),

        s* = argmin_s sum_k ||b + A_k s - m_k||^2 + ridge * tr(A^T A) / 8 * ||s - 1||^2,

    a linear least-squares problem (normal equations). This is what an engineer with the URDF and a tape measure
    does: the reference armfleet's learned adaptation is measured against.
    """
    from armfleet.robots.platforms import scaled

    q = np.asarray(q, np.float64)
    measured = np.asarray(measured, np.float64)
    points = chain_frames(robot.kin_params(), q).points  # (K, 9, 3)
    a = np.swapaxes(np.diff(points, axis=1), 1, 2).reshape(-1, 8)  # (3K, 8): segment i is column i
    rhs = (measured - points[:, 0]).reshape(-1)
    gram = a.T @ a
    lam = ridge * np.trace(gram) / 8
    factors = np.linalg.solve(gram + lam * np.eye(8), a.T @ rhs + lam * np.ones(8))
    factors = np.maximum(factors, 0.05)  # a degenerate fit must still be a robot
    calibrated = scaled(robot, factors, name=f"{robot.name}-calibrated")
    before = np.linalg.norm(points[:, -1] - measured, axis=-1)
    return ScaleCalibration(factors, calibrated, before, np.linalg.norm(calibrated.fk(q) - measured, axis=-1))
