"""Acting with an adapted policy: goals in, checked joint trajectories out (``armfleet act``).

For every goal (G, 3) the policy gives 14 joint commands (goal -> sub-policy mean -> kept decoder ->
denormalised radians). With ``refine`` (the default; beyond the paper) each trajectory is then bent, smoothly
over its 14 commands, so that its last command reaches the goal on the adapted policy's robot (the description,
with its tool point calibrated where the demonstrations showed it wrong): :func:`refine_commands`, a few damped
least-squares steps from the decoder's own last posture. The learned motion keeps its shape (the correction is a
few millimetres to centimetres at the tool); its end is as accurate as the robot model, not as the 938-parameter
decoder. With ``clip`` the commands are clipped to the position limits, as a position controller
would (and marked). Each trajectory is then refused, with its reason, when

1. a command is not finite or beyond +-2 pi: the goal lies far outside what the model knows;
2. a command leaves the position limits (without ``clip``);
3. the executed motion (home -> commands at equal intervals over ``duration`` s, linear in between) exceeds a
   velocity limit or collides, checked at ``DENSE`` postures per interval
   (:func:`armfleet.planning.trajectory.check_commands`);
4. its predicted reach, the tool point of the last command (float64 FK of the adapted policy's robot: the
   description, with its tool point calibrated where the demonstrations showed it wrong), misses the goal by
   more than ``max_error`` m; a goal that IK cannot reach either is named out of reach.

A trajectory that passes all four is *accepted*. :func:`plan_actions` decides, writing nothing; the CLI writes
all accepted trajectories only when none was refused, or, asked to (``--partial``), the accepted ones with
their goal indices.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import numpy as np

from armfleet.errors import ConfigError
from armfleet.planning.collision import collision_model
from armfleet.planning.trajectory import check_commands
from armfleet.robots.ik import IKConfig, solve_ik
from armfleet.robots.kinematics import chain_frames, jacobian_from_frames
from armfleet.validate import RADIAN_BOUND

#: the longest motion act plans (s): 14 commands over more than an hour is no reaching motion
MAX_DURATION = 3600.0
#: collision-check samples per command interval (the executed motion is linear between commands)
DENSE = 32
#: default accuracy threshold (m) of the predicted reach: with the end refinement a reachable goal is met on the
#: robot model to a micrometre; without it the shipped model reaches its run's novel robots to about 1.4 cm on
#: average (README, Results), so a miss above 3 cm means a goal or robot the model does not know
MAX_ERROR = 0.03


@dataclasses.dataclass(frozen=True)
class ActConfig:
    """duration: seconds from home to the last command; clip: clip position-limit violations instead of refusing;
    max_error: the largest predicted miss (m) of an accepted trajectory; refine: bend each trajectory so that its
    end reaches the goal on the robot model (:func:`refine_commands`)."""

    duration: float = 5.0
    clip: bool = False
    max_error: float = MAX_ERROR
    refine: bool = True

    def __post_init__(self):
        if not (isinstance(self.duration, int | float) and math.isfinite(self.duration)
                and 0 < self.duration <= MAX_DURATION):
            raise ConfigError(f"--duration {self.duration} is not a time in (0, {MAX_DURATION:g}] seconds: give the "
                              "motion's length, e.g. --duration 5")
        if not (isinstance(self.max_error, int | float) and math.isfinite(self.max_error) and self.max_error > 0):
            raise ConfigError(f"--max-error-cm {self.max_error * 100} is not a positive distance: e.g. "
                              f"--max-error-cm {MAX_ERROR * 100:g}")


@dataclasses.dataclass(frozen=True, eq=False)
class ActPlan:
    """What :func:`plan_actions` decided. goals (G, 3) m; commands (G, 14, 7) rad (after clipping); end (G, 3)
    predicted tool points (NaN where the commands are unusable); error (G,) m; clipped (G,) bool;
    refused: (goal index, reason) pairs; accepted (A,) the indices of the accepted goals."""

    goals: np.ndarray
    commands: np.ndarray
    end: np.ndarray
    error: np.ndarray
    clipped: np.ndarray
    refused: tuple[tuple[int, str], ...]

    @property
    def accepted(self) -> np.ndarray:
        bad = {g for g, _ in self.refused}
        return np.array([g for g in range(len(self.goals)) if g not in bad], dtype=np.int64)


def _outside_box(goal: np.ndarray, box) -> float:
    """How far (m) ``goal`` lies outside the workspace box (center, half extents); 0 inside."""
    center, half = (np.asarray(b, np.float64) for b in box)
    return float(np.linalg.norm(np.maximum(np.abs(goal - center) - half, 0.0)))


def format_point(x) -> str:
    """A position for a message: '[0.45, 0, 0.25]' (4 significant digits, any magnitude)."""
    return "[" + ", ".join(f"{float(v):.4g}" for v in np.asarray(x).reshape(-1)) + "]"


def plan_actions(policy, goals, cfg: ActConfig = ActConfig()) -> ActPlan:
    """Commands for ``goals`` (G, 3) from an :class:`~armfleet.policy.adapted.AdaptedPolicy`, each checked
    (module docstring). Writes nothing."""
    with np.errstate(all="ignore"):  # goals far outside the workspace overflow on purpose: they are refused
        return _plan(policy, np.asarray(goals, np.float64), cfg)


#: damped least-squares steps and damping (m^2) of :func:`refine_commands`
REFINE_STEPS, REFINE_DAMPING = 20, 1e-4


def refine_commands(robot, commands, goals, *, steps: int = REFINE_STEPS) -> np.ndarray:
    """Commands (G, 14, 7) bent so that the last one reaches ``goals`` (G, 3) on ``robot``.

    The last posture q_13 goes to q* by damped least squares on the robot's position Jacobian, from q_13 itself
    (dq = J^T (J J^T + lambda I)^-1 e, clipped to the limits, ``steps`` times); the whole trajectory then moves by
    w_k (q* - q_13) with w_k = s(t_k), s the minimum-jerk profile over the command times t_k = (k + 1) / 14, so
    the first command barely moves and the motion stays smooth. A goal the posture cannot reach moves it only as
    far as it gets; the checks after this decide."""
    commands = np.array(commands, np.float64)
    q = commands[:, -1].copy()
    params = robot.kin_params()
    for _ in range(steps):
        frames = chain_frames(params, q)
        err = goals - frames.points[..., -1, :]
        jac = jacobian_from_frames(frames)  # (G, 3, 7)
        jjt = jac @ np.swapaxes(jac, -1, -2) + REFINE_DAMPING * np.eye(3)
        q = np.clip(q + np.einsum("gji,gj->gi", jac, np.linalg.solve(jjt, err[..., None])[..., 0]),
                    robot.lower, robot.upper)
    t = np.arange(1, commands.shape[1] + 1) / commands.shape[1]
    w = t**3 * (10 - 15 * t + 6 * t * t)
    return commands + w[None, :, None] * (q - commands[:, -1])[:, None, :]


def _plan(policy, goals: np.ndarray, cfg: ActConfig) -> ActPlan:
    robot = policy.robot
    commands = np.asarray(policy.commands(goals), np.float64)
    usable = np.all(np.isfinite(commands) & (np.abs(commands) <= RADIAN_BOUND), axis=(1, 2))
    if cfg.refine and usable.any():
        commands[usable] = refine_commands(robot, commands[usable], goals[usable])
    clipped = np.zeros(len(goals), bool)
    if cfg.clip:
        before = commands
        commands = np.where(usable[:, None, None], np.clip(commands, robot.lower, robot.upper), commands)
        clipped = usable & np.any(before != commands, axis=(1, 2))
    end = np.full((len(goals), 3), np.nan)
    if usable.any():
        end[usable] = chain_frames(robot.kin_params(), commands[usable, -1]).points[..., -1, :]
    error = np.linalg.norm(end - goals, axis=-1)
    reasons: dict[int, str] = {}
    model = collision_model(robot)
    for g in range(len(goals)):
        if not usable[g]:
            reasons[g] = "the policy's commands are not finite joint values"
        elif (why := check_commands(robot, commands[g], model, duration=cfg.duration, dense=DENSE)) is not None:
            reasons[g] = why + ("" if cfg.clip or "limits" not in why else " (--clip clips it)")
    for g in range(len(goals)):
        if g not in reasons and not error[g] <= cfg.max_error:
            reasons[g] = f"misses the goal by {error[g] * 100:.2f} cm, more than --max-error-cm {cfg.max_error * 100:g}"
    # a goal the robot cannot reach at all is named so, whatever else went wrong: beyond the summed link lengths
    # from the base, or where IK stops short
    reach = float(np.linalg.norm(robot.origin_xyz, axis=1).sum() + np.linalg.norm(robot.tip_xyz))
    distance = np.linalg.norm(goals - robot.base_xyz, axis=-1)
    for g in reasons:
        if not distance[g] <= reach:
            reasons[g] = f"out of reach of {robot.name} (the goal is {distance[g]:.3g} m from its base, its reach " \
                         f"{reach:.3g} m)"
    ask = [g for g in sorted(reasons) if distance[g] <= reach]
    if ask:
        _, ik_err = solve_ik([robot], goals[ask], key=jax.random.PRNGKey(0), cfg=IKConfig())
        for g, e in zip(ask, ik_err[0]):
            if not e <= IKConfig().tolerance:
                reasons[g] = f"out of reach of {robot.name} (IK stops {e:.3g} m short)"
    box = getattr(policy, "box", None)
    for g, why in reasons.items():
        if box is not None and (d := _outside_box(goals[g], box)) > 0:
            reasons[g] = f"{why}; the goal lies {d:.3g} m outside the workspace the model was trained on"
    refused = tuple(sorted(reasons.items()))
    return ActPlan(goals=goals, commands=commands, end=end, error=error, clipped=clipped, refused=refused)
