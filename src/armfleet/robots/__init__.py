"""Robots: the four platforms, fleets of link-length variants, kinematics and inverse kinematics."""

from armfleet.robots.ik import IKConfig, inverse_kinematics, robot_id, solve_ik, stack_params
from armfleet.robots.kinematics import (
    KinParams,
    chain_frames,
    chain_points_xyz,
    fk_jit,
    jacobian_from_frames,
    tool_points,
)
from armfleet.robots.platforms import (
    PLACEMENT,
    PLATFORM_LETTER,
    PLATFORMS,
    WORKSPACE_CENTER,
    check_platform,
    load,
    make_fleet,
    scaled,
)
from armfleet.robots.robot import Robot

__all__ = [
    "PLACEMENT", "PLATFORM_LETTER", "PLATFORMS", "WORKSPACE_CENTER", "IKConfig", "KinParams", "Robot",
    "chain_frames", "chain_points_xyz", "check_platform", "inverse_kinematics", "robot_id", "fk_jit",
    "jacobian_from_frames", "load", "make_fleet", "scaled", "solve_ik", "stack_params", "tool_points",
]
