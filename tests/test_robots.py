"""Fleet construction, robot files, IK and input validation."""

import jax
import numpy as np
import pytest

from armfleet.errors import (ArmfleetError, FileFormatError, NonFiniteError, ShapeError, UnitsError,
                             UnknownPlatformError, UnreachableError)
from armfleet.robots import PLATFORMS, Robot, inverse_kinematics, load, make_fleet
from armfleet.robots.calibrate import calibrate_scales


def test_platform_names():
    assert PLATFORMS == ("yumi", "gen3", "panda", "baxter")
    for name in PLATFORMS:
        robot = load(name)
        assert robot.platform == name and len(robot.joint_names) == 7
        assert np.all(robot.lower < robot.home) and np.all(robot.home < robot.upper)


def test_fleet_is_reproducible_and_per_robot():
    a = make_fleet(["yumi", "panda"], 3, seed=7)
    b = make_fleet(["panda"], 5, seed=7)
    assert [r.name for r in a] == ["yumi_000", "yumi_001", "yumi_002", "panda_000", "panda_001", "panda_002"]
    # a robot depends on its platform, index and seed only
    for k in range(3):
        np.testing.assert_array_equal(a[3 + k].origin_xyz, b[k].origin_xyz)
    c = make_fleet(["panda"], 3, seed=8)
    assert not np.array_equal(c[0].origin_xyz, b[0].origin_xyz)
    scales = np.stack([r.link_scale for r in make_fleet(["gen3"], 50, seed=0)])
    assert scales.min() >= 0.8 and scales.max() <= 1.2 and scales.std() > 0.05


def test_fleet_scale_range_is_configurable():
    scales = np.stack([r.link_scale for r in make_fleet(["gen3"], 20, seed=0, scale_range=(0.95, 1.05))])
    assert scales.min() >= 0.95 and scales.max() <= 1.05


def test_robot_json_roundtrip(tmp_path, rng):
    robot = make_fleet(["baxter"], 1, seed=2)[0]
    robot.save(tmp_path / "r.json")
    back = Robot.load(tmp_path / "r.json")
    assert back.name == robot.name and back.joint_names == robot.joint_names
    q = rng.uniform(robot.lower, robot.upper, (10, 7))
    np.testing.assert_array_equal(back.fk(q), robot.fk(q))


def test_bad_inputs_give_one_line_errors(tmp_path):
    robot = load("panda")
    cases = [
        (lambda: load("ur5"), UnknownPlatformError, "ur5"),
        (lambda: make_fleet(["yumi", "kuka"], 1, 0), UnknownPlatformError, "kuka"),
        (lambda: robot.fk(np.zeros((3, 6))), ShapeError, "(3, 6)"),
        (lambda: robot.fk(np.full(7, np.nan)), NonFiniteError, "NaN"),
        (lambda: robot.fk(np.full(7, 45.0)), UnitsError, "radians"),
        (lambda: Robot.load(tmp_path / "missing.json"), FileFormatError, "does not exist"),
    ]
    (tmp_path / "bad.json").write_text("{not json")
    cases.append((lambda: Robot.load(tmp_path / "bad.json"), FileFormatError, "not valid JSON"))
    for call, kind, needle in cases:
        with pytest.raises(kind) as info:
            call()
        assert isinstance(info.value, ArmfleetError)
        message = str(info.value)
        assert needle in message and "\n" not in message


def test_ik_reaches_targets_and_rejects_unreachable():
    robot = load("gen3")
    targets = np.array([[0.45, 0.05, 0.25], [0.40, -0.1, 0.3]])
    q = inverse_kinematics(robot, targets, key=jax.random.PRNGKey(0))
    assert np.linalg.norm(robot.fk(q) - targets, axis=-1).max() < 1e-3
    assert np.all(q >= robot.lower) and np.all(q <= robot.upper)
    with pytest.raises(UnreachableError, match="out of reach"):
        inverse_kinematics(robot, [[3.0, 0.0, 0.3]], key=jax.random.PRNGKey(0))


def test_ik_postures_are_similar_on_similar_robots():
    """The null-space pull to home: a target gives nearby postures on two close variants."""
    from armfleet.robots import scaled, solve_ik

    base = load("panda")
    near = scaled(base, np.full(8, 1.02), name="near")
    targets = np.array([[0.45, 0.0, 0.25], [0.5, 0.1, 0.2], [0.4, -0.1, 0.3]])
    q, err = solve_ik([base, near], targets, key=jax.random.PRNGKey(0))
    assert err.max() < 1e-3
    assert np.abs(q[0] - q[1]).max() < 0.2


@pytest.mark.parametrize("platform", PLATFORMS)
def test_link_scale_calibration_recovers_a_variants_kinematics(platform):
    """5 end positions of a variant (link factors in [0.8, 1.2]) at random postures determine its FK: the tool
    point is linear in the 8 scale factors, so the least-squares fit leaves only the ridge's small bias."""
    rng = np.random.default_rng(7)
    nominal, true = load(platform), make_fleet((platform,), 1, seed=5)[0]
    q = rng.uniform(0.3 * nominal.lower, 0.3 * nominal.upper, (5, 7))
    cal = calibrate_scales(nominal, q, true.fk(q))
    assert cal.before.mean() > 0.01 and cal.after.max() < 2e-4
    held_out = rng.uniform(0.3 * nominal.lower, 0.3 * nominal.upper, (200, 7))
    assert np.abs(cal.robot.fk(held_out) - true.fk(held_out)).max() < 1e-3


def test_ik_and_straight_check_do_not_depend_on_the_thread_count():
    """The jitted chunks run on several threads (armfleet.executors.threads): the same bits as one thread, for
    IK over 3 chunks and for the planner's straight-motion check over 2 chunks."""
    from armfleet.data import TargetConfig, sample_targets
    from armfleet.planning import plan_fleet
    from armfleet.robots import solve_ik

    robots = make_fleet(PLATFORMS, 5, seed=1)  # 20 robots: 2 chunks of the straight check
    targets = sample_targets(TargetConfig(count=110), key=jax.random.PRNGKey(4))  # 2,200 pairs: 3 IK chunks
    one = solve_ik(robots, targets, key=jax.random.PRNGKey(0), threads=1)
    two = solve_ik(robots, targets, key=jax.random.PRNGKey(0), threads=2)
    for a, b in zip(one, two):
        np.testing.assert_array_equal(a, b)
    # the errors, computed a chunk of pairs at a time with a chain per pair, are Robot.fk's bit for bit
    q, err = one
    want = np.stack([np.linalg.norm(r.fk(q[i]) - targets, axis=-1) for i, r in enumerate(robots)])
    np.testing.assert_array_equal(err, want)
    ok = one[1] <= 1e-3
    planned = [plan_fleet(robots, one[0][:, :20], ok[:, :20], threads=t) for t in (1, 2)]
    for a, b in zip(*planned):
        np.testing.assert_array_equal(a, b)
