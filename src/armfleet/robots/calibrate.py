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
