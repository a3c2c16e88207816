"""Joint-space RRTConnect (OMPL) for motions whose straight path collides; then shortcut, smooth, re-check."""

from __future__ import annotations

import dataclasses

import numpy as np

from armfleet.errors import ConfigError, PlanningError
from armfleet.planning.collision import OK, collision_model, posture_reasons
from armfleet.planning.trajectory import TrajectoryConfig, check_path
from armfleet.robots.kinematics import chain_frames


@dataclasses.dataclass(frozen=True)
class RRTConfig:
    """time_limit (s) per planning query; resolution: OMPL's motion-check step as a fraction of the space."""

    time_limit: float = 2.0
    simplify_time: float = 0.5
    resolution: float = 0.002
    seed: int = 0

    def __post_init__(self):
        if self.time_limit <= 0 or not 0 < self.resolution < 1:
            raise ConfigError(f"invalid RRT config {self}: time_limit > 0 and 0 < resolution < 1")


def plan_rrt(robot, start, goal, *, boxes=(), traj: TrajectoryConfig = TrajectoryConfig(),
             cfg: RRTConfig = RRTConfig()) -> np.ndarray:
    """Waypoints (M, 7) of a valid joint path from ``start`` to ``goal`` around the table, the arm and ``boxes``.

    The returned path passes :func:`check_path` under ``traj`` (limits, speed, dense collision checks).
    Raises :class:`PlanningError` when no valid path is found in ``cfg.time_limit``.
    """
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    ou.setLogLevel(ou.LogLevel.LOG_NONE)
    ou.RNG.setSeed(cfg.seed) if hasattr(ou, "RNG") and hasattr(ou.RNG, "setSeed") else None
    params = robot.kin_params()
    model = collision_model(robot)

    def valid(state) -> bool:
        q = np.array([state[i] for i in range(7)])
        return bool(posture_reasons(chain_frames(params, q).points, model, boxes, np) == OK)

    space = ob.RealVectorStateSpace(7)
    bounds = ob.RealVectorBounds(7)
    for i in range(7):
        bounds.setLow(i, float(robot.lower[i]))
        bounds.setHigh(i, float(robot.upper[i]))
    space.setBounds(bounds)
    setup = og.SimpleSetup(space)
    setup.setStateValidityChecker(valid)
    s, g = space.allocState(), space.allocState()
    for i in range(7):
        s[i], g[i] = float(start[i]), float(goal[i])
    setup.setStartAndGoalStates(s, g)
    info = setup.getSpaceInformation()
    info.setStateValidityCheckingResolution(cfg.resolution)
    setup.setPlanner(og.RRTConnect(info))
    if not setup.solve(cfg.time_limit) or not setup.haveExactSolutionPath():
        raise PlanningError(f"RRTConnect found no path for robot {robot.name!r} in {cfg.time_limit} s")
    path = setup.getSolutionPath()
    rough = _states(path)
    simplifier = og.PathSimplifier(info)
    simplifier.shortcutPath(path) if hasattr(simplifier, "shortcutPath") else simplifier.reduceVertices(path)
    simplifier.simplify(path, cfg.simplify_time)
    smooth = _states(path)
    args = (params, model, robot.lower, robot.upper, robot.velocity, traj, boxes, np)
    for candidate in (smooth, rough):
        if check_path(candidate, *args) == OK:
            return candidate
    raise PlanningError(f"the RRT path of robot {robot.name!r} fails the dense check after smoothing")


def _states(path) -> np.ndarray:
    return np.array([[path.getState(k)[i] for i in range(7)] for k in range(path.getStateCount())])
