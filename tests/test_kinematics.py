"""Kinematics against pinocchio on the official URDFs, Jacobians against finite differences, JAX against NumPy."""

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from armfleet.robots import PLATFORMS, fk_jit, jacobian_from_frames, chain_frames, load, make_fleet, scaled
from armfleet.robots.urdf import find_package_urdf

SOURCES = {
    "yumi": "rtbdata/xacro/yumi_description/urdf/yumi.urdf",
    "gen3": "rtbdata/xacro/kortex_description/arms/gen3/7dof/urdf/GEN3_URDF_V12.urdf",
    "panda": "cmeel.prefix/share/example-robot-data/robots/panda_description/urdf/panda.urdf",
    "baxter": "cmeel.prefix/share/example-robot-data/robots/baxter_description/urdf/baxter.urdf",
}


def random_q(robot, n, rng):
    return rng.uniform(robot.lower, robot.upper, size=(n, 7))


def pin_positions(urdf_path, robot, qs, base_frame):
    """Tool point of ``robot.tip_link`` relative to ``base_frame`` by pinocchio, for our joints set to qs."""
    model = pin.buildModelFromUrdf(str(urdf_path))
    data = model.createData()
    tip, base = model.getFrameId(robot.tip_link), model.getFrameId(base_frame)
    out = []
    for q in qs:
        full = pin.neutral(model)
        for name, value in zip(robot.joint_names, q):
            joint = model.joints[model.getJointId(name)]
            if joint.nq == 2:  # continuous joint: (cos, sin)
                full[joint.idx_q:joint.idx_q + 2] = np.cos(value), np.sin(value)
            else:
                full[joint.idx_q] = value
        pin.framesForwardKinematics(model, data, full)
        out.append((data.oMf[base].inverse() * data.oMf[tip]).translation.copy())
    return np.array(out)


@pytest.mark.parametrize("name", PLATFORMS)
def test_nominal_fk_matches_official_urdf(name, rng):
    robot = load(name)
    qs = random_q(robot, 200, rng)
    expected = pin_positions(find_package_urdf(SOURCES[name]), robot, qs, robot.base_link)
    ours = robot.fk(qs) - robot.base_xyz  # bases stand unrotated on the table
    np.testing.assert_allclose(ours, expected, atol=1e-6, rtol=0)


def test_exported_variant_urdf_agrees_with_fk(tmp_path, rng):
    for robot in make_fleet(PLATFORMS, 2, seed=5):
        path = tmp_path / f"{robot.name}.urdf"
        robot.to_urdf(path)
        qs = random_q(robot, 50, rng)
        np.testing.assert_allclose(robot.fk(qs), pin_positions(path, robot, qs, "world"), atol=1e-9, rtol=0)


def test_tool_points_inside_out_equal_the_frames_and_pinocchio(tmp_path, rng):
    """tool_points (the point only, applied from the tip inwards) against chain_frames' tool point in float64
    (the same maths, so to rounding) and against pinocchio on exported variant URDFs; its float32 JAX form
    (the task-space term, EM's reward) to 2 micrometres."""
    import jax.numpy as jnp

    from armfleet.robots import tool_points

    for robot in make_fleet(PLATFORMS, 2, seed=7):
        params, qs = robot.kin_params(), random_q(robot, 100, rng)
        ours = tool_points(params, qs, np)
        np.testing.assert_allclose(ours, chain_frames(params, qs).points[:, -1], atol=1e-12, rtol=0)
        path = tmp_path / f"{robot.name}.urdf"
        robot.to_urdf(path)
        np.testing.assert_allclose(ours, pin_positions(path, robot, qs, "world"), atol=1e-9, rtol=0)
        f32 = type(params)(*(jnp.asarray(a, jnp.float32) for a in params))
        np.testing.assert_allclose(np.asarray(tool_points(f32, jnp.asarray(qs, jnp.float32))), ours, atol=2e-6,
                                   rtol=0)


def test_frames_of_a_chain_per_posture_are_each_chains_bits(rng):
    """chain_frames with the robots' parameters stacked per posture (as solve_ik measures its errors) gives the
    frames of each robot's own call, bit for bit, in float64 NumPy."""
    from armfleet.robots import stack_params

    robots = make_fleet(PLATFORMS, 3, seed=4)
    qs = np.stack([random_q(robot, 40, rng) for robot in robots])  # (R, 40, 7)
    idx = rng.permutation(np.repeat(np.arange(len(robots)), 40))  # the pairs in any order
    picks = np.array([np.flatnonzero(idx == r) for r in range(len(robots))])  # (R, 40): pair of each posture
    flat = np.empty((len(idx), 7))
    flat[picks] = qs
    per_pair = type(robots[0].kin_params())(*(f[idx] for f in stack_params(robots, np.float64)))
    got = chain_frames(per_pair, flat)
    for r, robot in enumerate(robots):
        want = chain_frames(robot.kin_params(), qs[r])
        for a, b in zip(got, want):
            np.testing.assert_array_equal(a[picks[r]], b)


def test_chain_points_in_components_equal_the_frames_points(rng):
    """chain_points_xyz (every 3 x 3 product written out, for XLA) gives chain_frames' 9 points: in float64 to
    rounding, in float32 under jit with the robots' parameters broadcast against a batch of postures (as the
    straight-motion check calls it) to 2 micrometres."""
    import jax
    import jax.numpy as jnp

    from armfleet.robots import chain_points_xyz, stack_params

    robots = make_fleet(PLATFORMS, 2, seed=9)
    qs = np.stack([random_q(robot, 50, rng) for robot in robots])  # (R, 50, 7)
    want = np.stack([chain_frames(r.kin_params(), q).points for r, q in zip(robots, qs)])  # (R, 50, 9, 3)
    for r, robot in enumerate(robots):
        ours = chain_points_xyz(robot.kin_params(), qs[r], np)
        got = np.stack([np.stack(np.broadcast_arrays(*p, qs[r][:, 0]), -1)[:, :3] for p in ours], -2)
        np.testing.assert_allclose(got, want[r], atol=1e-12, rtol=0)
    per_robot = type(robots[0].kin_params())(*(jnp.asarray(f[:, None], jnp.float32) for f in stack_params(robots)))
    points = jax.jit(lambda p, q: [jnp.stack(jnp.broadcast_arrays(*pt, q[..., 0]), -1)[..., :3]
                                   for pt in chain_points_xyz(p, q)])(per_robot, jnp.asarray(qs, jnp.float32))
    np.testing.assert_allclose(np.stack([np.asarray(p) for p in points], -2), want, atol=2e-6, rtol=0)


def test_variants_differ_from_nominal():
    nominal = load("panda")
    variant = make_fleet(["panda"], 1, seed=0)[0]
    assert np.abs(variant.fk(nominal.home) - nominal.fk(nominal.home)).max() > 1e-3


@pytest.mark.parametrize("name", PLATFORMS)
def test_jacobian_matches_finite_differences(name, rng):
    robot = load(name)
    params = robot.kin_params()
    for q in random_q(robot, 20, rng):
        jac = jacobian_from_frames(chain_frames(params, q))
        h = 1e-6
        fd = np.stack([(robot.fk(q + h * e) - robot.fk(q - h * e)) / (2 * h) for e in np.eye(7)], axis=-1)
        np.testing.assert_allclose(jac, fd, atol=1e-7)


def test_jax_fk_agrees_with_float64(rng):
    import jax.numpy as jnp

    for robot in make_fleet(PLATFORMS, 1, seed=1):
        qs = random_q(robot, 1000, rng)
        params = type(robot.kin_params())(*(jnp.asarray(a, jnp.float32) for a in robot.kin_params()))
        np.testing.assert_allclose(np.asarray(fk_jit(params, jnp.asarray(qs, jnp.float32))), robot.fk(qs), atol=2e-6)


@settings(max_examples=30, deadline=None)
@given(c=st.floats(0.5, 2.0), seed=st.integers(0, 2**16), platform=st.sampled_from(PLATFORMS))
def test_uniform_link_scaling_scales_positions_about_the_base(c, seed, platform):
    """Scaling every joint-origin translation by c scales every point of the chain about the base by c."""
    robot = load(platform)
    q = np.random.default_rng(seed).uniform(robot.lower, robot.upper, size=(5, 7))
    big = scaled(robot, np.full(8, c), name="big")
    np.testing.assert_allclose(big.fk(q) - robot.base_xyz, c * (robot.fk(q) - robot.base_xyz), atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**16), platform=st.sampled_from(PLATFORMS))
def test_reach_is_bounded_by_the_link_lengths(seed, platform):
    robot = make_fleet([platform], 1, seed=seed)[0]
    q = np.random.default_rng(seed).uniform(robot.lower, robot.upper, size=(20, 7))
    bound = np.linalg.norm(robot.origin_xyz, axis=1).sum() + np.linalg.norm(robot.tip_xyz)
    assert np.all(np.linalg.norm(robot.fk(q) - robot.base_xyz, axis=-1) <= bound + 1e-12)
