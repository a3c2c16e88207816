"""Planning: the capsule collision model, minimum-jerk trajectories, and RRTConnect via OMPL."""

from armfleet.planning.collision import (
    REASONS,
    Box,
    CollisionModel,
    collision_model,
    posture_reasons,
    posture_reasons_xyz,
    stack_models,
)
from armfleet.planning.planner import PLANNERS, plan_fleet, straight_check
from armfleet.planning.rrt import RRTConfig, plan_rrt
from armfleet.planning.trajectory import TrajectoryConfig, check_path, commands, min_jerk, posture_codes, sample_path

__all__ = [
    "PLANNERS", "REASONS", "Box", "CollisionModel", "RRTConfig", "TrajectoryConfig", "check_path",
    "collision_model", "commands", "min_jerk", "plan_fleet", "plan_rrt", "posture_codes", "posture_reasons",
    "posture_reasons_xyz", "sample_path", "stack_models", "straight_check",
]
