"""`act` never writes an unsafe or far-off trajectory: a property test over goals inside and far outside the
workspace and durations from 0 to inf, each written trajectory checked independently (pinocchio for the reach,
our own collision model at other, denser postures than act checks)."""

import math

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from armfleet.data.trajectories import read_trajectories, write_trajectories
from armfleet.errors import ConfigError
from armfleet.planning.collision import OK, collision_model, posture_reasons
from armfleet.policy.act import ActConfig, plan_actions
from armfleet.policy.adapted import load_adapted
from armfleet.robots.kinematics import chain_frames


@pytest.fixture(scope="module")
def policy(panda_adapted):
    return load_adapted(panda_adapted / "adapted")


@pytest.fixture(scope="module")
def pin_arm(policy, tmp_path_factory):
    path = tmp_path_factory.mktemp("urdf") / "robot.urdf"
    policy.robot.to_urdf(path)
    model = pin.buildModelFromUrdf(str(path))
    return model, model.createData(), model.getFrameId(policy.robot.tip_link)


def pin_fk(arm, q):
    model, data, tool = arm
    pin.framesForwardKinematics(model, data, np.asarray(q, float))
    return data.oMf[tool].translation.copy()


inside = st.tuples(st.floats(0.35, 0.55), st.floats(-0.12, 0.12), st.floats(0.17, 0.33))
far = st.tuples(st.floats(-1e6, 1e6), st.floats(-1e6, 1e6), st.floats(-1e6, 1e6))
huge = st.tuples(st.sampled_from([1e300, -1e308, 3.0]), st.floats(-5, 5), st.floats(-5, 5))
durations = st.one_of(st.sampled_from([0.0, 1e-9, 0.05, 1.0, 5.0, 3600.0, 1e6, math.inf, -math.inf, math.nan, -1.0]),
                      st.floats(0.01, 100.0))


@settings(max_examples=40, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(goals=st.lists(st.one_of(inside, inside, far, huge), min_size=1, max_size=6), duration=durations,
       clip=st.booleans(), max_error_cm=st.sampled_from([0.5, 3.0, 20.0]))
def test_act_writes_only_safe_accurate_trajectories(policy, pin_arm, tmp_path_factory, goals, duration, clip,
                                                    max_error_cm):
    robot = policy.robot
    try:
        cfg = ActConfig(duration=duration, clip=clip, max_error=max_error_cm / 100)
    except ConfigError:
        assert not (math.isfinite(duration) and 0 < duration <= 3600)
        return
    goals = np.asarray(goals, float)
    plan = plan_actions(policy, goals, cfg)
    assert len(plan.accepted) + len(plan.refused) == len(goals)
    if len(plan.accepted) == 0:
        return
    path = tmp_path_factory.mktemp("act") / "t.npz"
    write_trajectories(path, robot.joint_names, plan, cfg.duration)
    joints, written_duration = read_trajectories(path)
    with np.load(path) as npz:
        index = npz["goal_index"]
    assert written_duration == pytest.approx(cfg.duration)
    assert joints.shape == (len(plan.accepted), 14, 7)
    model = collision_model(robot)
    dt = cfg.duration / 14
    for traj, g in zip(joints, index):
        assert np.all(np.isfinite(traj))
        assert np.all(traj >= robot.lower - 1e-9) and np.all(traj <= robot.upper + 1e-9)
        steps = np.diff(np.concatenate([robot.home[None], traj]), axis=0)
        assert np.all(np.abs(steps) / dt <= robot.velocity * (1 + 1e-9))
        path_q = np.concatenate([robot.home[None], traj])
        u = np.linspace(0, 1, 47)[:, None, None]  # act checks k/32 of each interval; these are k/46
        dense = (path_q[:-1][None] + u * np.diff(path_q, axis=0)[None]).reshape(-1, 7)
        assert np.all(posture_reasons(chain_frames(robot.kin_params(), dense).points, model, (), np) == OK)
        reach = np.linalg.norm(pin_fk(pin_arm, traj[-1]) - goals[g])
        assert reach <= cfg.max_error + 1e-9


def test_partial_output_names_the_goals(policy, tmp_path):
    goals = np.array([[0.45, 0.0, 0.25], [5.0, 0.0, 0.0], [0.5, -0.05, 0.22]])
    plan = plan_actions(policy, goals, ActConfig(max_error=0.5))
    assert [g for g, _ in plan.refused] == [1] and "outside the workspace" in plan.refused[0][1]
    for suffix in (".npz", ".csv", ".json"):
        write_trajectories(tmp_path / f"t{suffix}", policy.robot.joint_names, plan, 5.0)
        joints, duration = read_trajectories(tmp_path / f"t{suffix}")
        np.testing.assert_allclose(joints, plan.commands[[0, 2]], atol=1e-9)
        assert duration == pytest.approx(5.0)


def test_refinement_bends_the_end_onto_the_goal_and_keeps_the_motion(policy):
    """refine_commands moves the last command onto the goal on the robot model (reachable goals inside the
    workspace: to a micrometre), by a smooth minimum-jerk ramp: the first command moves under 1% of the last one's
    correction, and the refined commands equal the unrefined ones with refine=False."""
    from armfleet.policy.act import refine_commands

    goals = np.array([[0.45, 0.0, 0.25], [0.52, -0.08, 0.2], [0.38, 0.1, 0.3]])
    raw = plan_actions(policy, goals, ActConfig(max_error=1.0, refine=False))
    np.testing.assert_allclose(raw.commands, policy.commands(goals))
    refined = refine_commands(policy.robot, raw.commands, goals)
    np.testing.assert_allclose(policy.robot.fk(refined[:, -1]), goals, atol=1e-6)
    moved = np.abs(refined - raw.commands).max(axis=-1)  # (G, 14)
    assert np.all(moved[:, 0] <= 0.01 * moved[:, -1] + 1e-12) and np.all(np.diff(moved, axis=1) >= -1e-12)
    plan = plan_actions(policy, goals, ActConfig(max_error=0.001))
    assert len(plan.accepted) == 3 and plan.error.max() < 1e-6
