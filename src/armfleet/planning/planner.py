"""Trajectories for a whole fleet: the straight joint-space motion where it is valid, RRTConnect where not."""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from armfleet.errors import ConfigError, PlanningError
from armfleet.executors.threads import thread_map
from armfleet.planning.collision import IK_FAILED, OBSTACLE, OK, PLANNING_FAILED, SELF, TABLE, collision_model
from armfleet.planning.collision import stack_models
from armfleet.planning.rrt import RRTConfig, plan_rrt
from armfleet.planning.trajectory import (
    TrajectoryConfig,
    commands,
    path_reason,
    posture_codes,
    straight_commands,
    straight_samples,
)
from armfleet.robots.ik import stack_params
from armfleet.robots.kinematics import KinParams
from armfleet.shapes import size_class

PLANNERS = ("auto", "straight", "rrt")
#: planner codes stored per trajectory
STRAIGHT, RRT, NONE = 0, 1, -1
CHUNK = 16  # robots per jitted call of the straight-line check
#: a call of N <= PAD_GOALS_UP_TO goals per robot is padded to a power of two goals (at least 64), repeating
#: them: every fleet of up to 128 targets then runs one of two programs (about 5 s each to compile on 2 cores;
#: the test suite compiled one per target count). A padded goal changes no other goal's codes (tested)
PAD_GOALS_UP_TO = 128


def _goal_columns(n: int) -> int:
    """The compiled number of goals per robot of a call with n goals."""
    return size_class(n, least=64, up_to=PAD_GOALS_UP_TO)


def _layout(n_r: int, n_t: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rows of the straight check's calls: row b checks robot ``robot[b]`` at goals ``goal[b]`` (B, C), of
    which ``real[b]`` (B, C) are the pairs it decides (the rest repeat one of its goals, up to the compiled
    number). A fleet of at least CHUNK robots is one row per robot with every goal. A smaller one shares each
    robot's goals out over CHUNK // R rows, so that one call of CHUNK rows checks every pair once (a reference
    robot's 1,200 goals: 16 rows of 75, where one row of 1,200 repeated 16 times was checked 16 times over), in
    the program of a fleet of that many goals (the quick preset's reference and dataset share one)."""
    if n_r >= CHUNK:
        width = _goal_columns(n_t)
        return np.arange(n_r), np.tile(np.arange(width) % n_t, (n_r, 1)), np.tile(np.arange(width) < n_t, (n_r, 1))
    k = CHUNK // n_r  # rows per robot
    m = -(-n_t // k)  # goals per row (the last rows of a robot may hold fewer, or none)
    width = _goal_columns(m)
    j = np.arange(width) % m
    first = np.arange(k)[:, None] * m  # (k, 1): each row's first goal
    real = np.tile((np.arange(width) < m) & (first + j < n_t), (n_r, 1))
    goal = np.tile(np.minimum(first + j, n_t - 1), (n_r, 1))  # a row past the last goal repeats the last one
    return np.repeat(np.arange(n_r), k), goal, real


class _BoxValues(NamedTuple):
    """A box as :func:`posture_reasons_xyz` reads it, its six numbers traced (``_box_values``' rows)."""

    center: tuple
    half_extents: tuple


def _box_values(boxes) -> np.ndarray:
    """The boxes' centres and half extents (B, 2, 3) float32: the straight check takes them as an argument, not
    as constants of its program, so that every set of B boxes, wherever they stand, runs one compiled program
    (the suite compiled one per box placement, about 10 s each on 2 cores). The float32 values are the ones the
    constants were, so the codes are the same."""
    return np.asarray([(b.center, b.half_extents) for b in boxes], np.float32).reshape(len(boxes), 2, 3)


@partial(jax.jit, static_argnames=("cfg",))
def _straight_chunk(params, model, lower, upper, velocity, home, goals, boxes, cfg):
    """Straight motions home -> goals (C, N, 7) of a chunk of C robots: reason codes of the motion and of the
    goal posture alone (C, N); ``boxes`` (B, 2, 3) from :func:`_box_values`. Written on the whole batch (the
    robots' parameters broadcast against their goals and samples) rather than vmapped: the same operations,
    traced once instead of through two levels of ``vmap`` (its tracing cost 0.6 s per compiled program). (The
    commands themselves are computed once, in float64, by ``straight_commands``.)"""
    boxes = tuple(_BoxValues(tuple(b[0]), tuple(b[1])) for b in boxes)
    per = lambda tree, extra: type(tree)(*(f.reshape(f.shape[:1] + (1,) * extra + f.shape[1:]) for f in tree))  # noqa: E731
    dense = straight_samples(home[:, None, :], goals, cfg.dense_times(), jnp)  # (C, N, K, 7)
    codes = posture_codes(per(params, 2), dense, per(model, 2), boxes, jnp)  # (C, N, K)
    motion = path_reason(dense, codes, *(a[:, None, :] for a in (lower, upper, velocity)), cfg, jnp)
    return motion, posture_codes(per(params, 1), goals, per(model, 1), boxes, jnp)


def straight_check(robots, goals, *, traj: TrajectoryConfig = TrajectoryConfig(), boxes=(), progress=None,
                   threads: int | None = None):
    """The straight motions home -> goals (R, N, 7) of R robots, in the jitted check's float32: the motion's
    reason codes (R, N) int8 (``collision.REASONS``) and whether the goal posture alone is free (R, N) bool.
    ``progress(n_robots_done)`` as chunks finish; ``threads`` as in :func:`plan_fleet`. The codes of a pair do
    not depend on the layout of the calls (:func:`_layout`; tested)."""
    boxes = tuple(boxes)
    n_r, n_t = goals.shape[:2]
    reason = np.full((n_r, n_t), IK_FAILED, dtype=np.int8)
    goal_ok = np.zeros((n_r, n_t), dtype=bool)
    if n_r == 0 or n_t == 0:
        return reason, goal_ok
    params = stack_params(robots)
    models = stack_models([collision_model(r) for r in robots])
    limits = [np.stack([getattr(r, f) for r in robots]) for f in ("lower", "upper", "velocity", "home")]
    row_robot, row_goal, row_real = _layout(n_r, n_t)
    box_arrays = jax.device_put(_box_values(boxes))
    n_rows = len(row_robot)

    def chunk(start):
        rows = np.arange(start, start + CHUNK) % n_rows  # fixed chunk shape: wrap around instead of padding
        idx = row_robot[rows]
        take = lambda a: jnp.asarray(a[idx], jnp.float32)  # noqa: E731
        code, goal_code = _straight_chunk(
            KinParams(*(take(f) for f in params)), type(models)(*(jnp.asarray(f[idx]) for f in models)),
            *(take(a) for a in limits), jnp.asarray(goals[idx[:, None], row_goal[rows]], jnp.float32), box_arrays,
            traj,
        )
        keep = slice(0, min(CHUNK, n_rows - start))
        return np.asarray(code)[keep], np.asarray(goal_code)[keep]

    starts = range(0, n_rows, CHUNK)
    for start, (code, goal_code) in zip(starts, thread_map(chunk, starts, threads=threads)):
        rows = slice(start, start + CHUNK)
        real = row_real[rows]
        r, n = np.broadcast_to(row_robot[rows, None], real.shape)[real], row_goal[rows][real]
        reason[r, n] = code[real]
        goal_ok[r, n] = goal_code[real] == OK
        if progress is not None:
            progress(min(row_robot[min(start + CHUNK, n_rows) - 1] + 1, n_r))
    return reason, goal_ok


def plan_fleet(robots, goals, ik_ok, *, planner: str = "auto", traj: TrajectoryConfig = TrajectoryConfig(),
               rrt: RRTConfig = RRTConfig(), boxes=(), progress=None, threads: int | None = None):
    """Trajectories from each robot's home to its IK goals.

    goals (R, N, 7) goal postures; ik_ok (R, N) whether IK reached the target. Returns trajectories
    (R, N, steps, 7) float64, reason codes (R, N) int8 (see ``collision.REASONS``) and the planner used
    (R, N) int8 (0 straight, 1 RRT, -1 none). ``progress(n_robots_done)`` is called as chunks finish; the
    jitted checks run on ``threads`` threads (None: every core), which does not change the result.
    """
    if planner not in PLANNERS:
        raise ConfigError(f"unknown planner {planner!r}: choose one of {', '.join(PLANNERS)}")
    boxes = tuple(boxes)
    n_r, n_t = goals.shape[:2]
    reason, goal_ok = straight_check(robots, goals, traj=traj, boxes=boxes, progress=progress, threads=threads)
    used = np.full((n_r, n_t), STRAIGHT, dtype=np.int8)
    # float64 commands, so the last command is the IK goal exactly
    traj_out = straight_commands(np.stack([r.home for r in robots])[:, None, :], goals, traj)
    collided = np.isin(reason, (TABLE, SELF, OBSTACLE))
    # a goal posture that itself collides cannot be planned to: it keeps its collision reason
    todo = np.argwhere(ik_ok & goal_ok & (collided if planner == "auto" else (planner == "rrt")))
    for r, n in todo:
        try:
            path = plan_rrt(robots[r], robots[r].home, goals[r, n], boxes=boxes, traj=traj, cfg=rrt)
        except PlanningError:
            reason[r, n], used[r, n] = PLANNING_FAILED, RRT
            continue
        traj_out[r, n] = commands(path, traj)
        reason[r, n], used[r, n] = OK, RRT
    reason[~ik_ok] = IK_FAILED
    used[~ik_ok] = NONE
    return traj_out, reason, used
