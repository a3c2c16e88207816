"""The picking YuMi: the right arm of the official description with its servo gripper, and its variants.

The tool point is the centre between the two fingertips (the grasp point): in the frame of ``yumi_link_7_r`` it
lies at z = 0.007 (flange to gripper base, rotated pi about z) + 0.0837 (gripper base to the finger joints) +
0.0522 (the finger's length, measured on the URDF's finger mesh) = 0.1429 m. A gripper ``d`` metres longer
lengthens both fingers by ``d`` and moves the tool point by ``d`` along the tool axis; the tool frame's x axis is
the fingers' closing direction. The fleet of the meta-learner varies the arm's seven link translations (as
scenario (a) does) and the gripper length; the test robots are the nominal arm with four gripper lengths.
"""

from __future__ import annotations

import numpy as np

from armfleet.errors import ConfigError
from armfleet.robots.platforms import load, scaled
from armfleet.robots.robot import Robot

#: link_7 flange -> gripper base (m), from the URDF's ``yumi_link_7_r_joint``
GRIPPER_BASE_Z = 0.007
#: gripper base -> finger joints (m), from ``gripper_r_joint``
FINGER_ORIGIN_Z = 0.0837
#: fingertip distance from the finger joint (m): the finger mesh's extent along z
FINGER_LENGTH = 0.0522
#: flange -> tool point of the nominal gripper (m)
TOOL_Z = GRIPPER_BASE_Z + FINGER_ORIGIN_Z + FINGER_LENGTH
#: the fingers' stroke: each finger travels 0 .. 0.025 m, so the opening is 0 .. 0.05 m
FINGER_STROKE = 0.025
#: the paper's test grippers: this much longer than the original (m)
TEST_GRIPPERS = (-0.01, 0.0, 0.01, 0.02)
#: home posture of the picking arm: the gripper pointing down about 0.2 m above the middle of the table's
#: picking area (computed once by :func:`armfleet.picking.ik.pose_ik` from the reaching home, rounded to 1e-3)
HOME = (-0.545, -0.508, -0.7, 1.189, -0.293, -0.25, -0.291)


def picking_robot(gripper: float = 0.0, *, link_scale=None, name: str | None = None) -> Robot:
    """The YuMi right arm with a gripper ``gripper`` metres longer than the original (negative: shorter), and
    optionally its seven link translations scaled by ``link_scale`` (7,)."""
    if not -0.04 <= float(gripper) <= 0.06:
        raise ConfigError(f"gripper length change {gripper} m is outside [-0.04, 0.06]: give metres, e.g. 0.01")
    base = load("yumi")
    robot = base.replace(name=name or f"yumi_gripper_{gripper * 100:+.1f}cm", tip_xyz=(0.0, 0.0, TOOL_Z + gripper),
                         tip_rpy=(0.0, 0.0, np.pi), home=HOME)
    if link_scale is not None:
        factors = np.concatenate([np.asarray(link_scale, dtype=np.float64).reshape(7), [1.0]])
        robot = scaled(robot, factors, name=robot.name)
    return robot


def gripper_change(robot: Robot) -> float:
    """How much longer (m) the robot's gripper is than the original, from its tool offset."""
    return float(robot.tip_xyz[2] - TOOL_Z)


def picking_fleet(n: int, *, seed: int = 0, link_range=(0.9, 1.1), gripper_range=(-0.02, 0.03)) -> list[Robot]:
    """``n`` training variants: link factors uniform in ``link_range`` and gripper changes uniform in
    ``gripper_range`` (m), robot ``k`` from ``fold_in(PRNGKey(seed), k)`` (independent of ``n``)."""
    import jax

    lo, hi = link_range
    g_lo, g_hi = gripper_range
    if not (0 < lo <= hi and g_lo <= g_hi):
        raise ConfigError(f"invalid fleet ranges link {link_range}, gripper {gripper_range}")
    root = jax.random.fold_in(jax.random.PRNGKey(seed), 0x9C)  # stream id: the picking fleet
    fleet = []
    for k in range(n):
        u = np.asarray(jax.random.uniform(jax.random.fold_in(root, k), (8,)), dtype=np.float64)
        fleet.append(picking_robot(g_lo + (g_hi - g_lo) * u[7], link_scale=lo + (hi - lo) * u[:7],
                                   name=f"pick_{k:03d}"))
    return fleet


def gripper_robots() -> list[Robot]:
    """The four test YuMis of Sec. V-D: nominal arm, gripper -1, 0, +1, +2 cm."""
    return [picking_robot(d, name=f"gripper{d * 100:+.0f}cm") for d in TEST_GRIPPERS]
