"""Trajectories: timing, dense checks, collision model, and RRTConnect around an obstacle."""

import numpy as np
import pytest

from armfleet.planning import Box, TrajectoryConfig, check_path, collision_model, commands, plan_rrt, posture_reasons
from armfleet.planning.collision import OBSTACLE, OK, SELF, TABLE, segment_distance
from armfleet.planning.planner import plan_fleet
from armfleet.planning.trajectory import straight_commands
from armfleet.robots import load


def test_segment_distance_against_brute_force(rng):
    for _ in range(200):
        p1, q1, p2, q2 = rng.normal(size=(4, 3))
        s = np.linspace(0, 1, 401)
        a = p1 + s[:, None] * (q1 - p1)
        b = p2 + s[:, None] * (q2 - p2)
        brute = np.linalg.norm(a[:, None] - b[None], axis=-1).min()
        assert segment_distance(p1, q1, p2, q2, np) == pytest.approx(brute, abs=5e-3)
        assert segment_distance(p1, q1, p2, q2, np) <= brute + 1e-12


def test_min_jerk_commands_start_and_end_at_rest():
    robot = load("panda")
    goal = robot.home + 0.3
    cfg = TrajectoryConfig()
    cmd = commands(np.stack([robot.home, goal]), cfg)
    assert cmd.shape == (14, 7)
    np.testing.assert_allclose(cmd[-1], goal)
    np.testing.assert_allclose(straight_commands(robot.home, goal, cfg), cmd, atol=1e-12)
    steps = np.diff(np.concatenate([robot.home[None], cmd]), axis=0)
    assert np.abs(steps[0]).max() < 0.05 * np.abs(steps).max()  # slow start
    assert np.abs(steps[-1]).max() < 0.05 * np.abs(steps).max()  # slow stop


def test_collision_model_detects_table_and_self_contact():
    robot = load("panda")
    model = collision_model(robot)
    assert posture_reasons(robot.joint_positions(robot.home), model, (), np) == OK
    down = robot.home.copy()
    down[1] = 1.7  # shoulder forward: the arm dives through the table
    assert posture_reasons(robot.joint_positions(down), model, (), np) == TABLE


def test_self_collision_agrees_with_brute_force(rng):
    """On random postures, the capsule check equals a brute-force distance over points sampled on each axis."""
    robot = load("baxter")
    model = collision_model(robot)
    u = np.linspace(0, 1, 101)[:, None]
    n_self = 0
    for q in rng.uniform(robot.lower, robot.upper, (300, 7)):
        pts = robot.joint_positions(q)
        code = posture_reasons(pts, model, (), np)
        if code == TABLE:
            continue
        gap = np.inf
        for i, j in zip(*np.nonzero(model.check_pairs)):
            a = pts[i] + u * (pts[i + 1] - pts[i])
            b = pts[j] + u * (pts[j + 1] - pts[j])
            gap = min(gap, np.linalg.norm(a[:, None] - b[None], axis=-1).min() - 2 * model.radius)
        if abs(gap) < 5e-3:
            continue  # borderline: the sampled distance is only approximate
        assert (code == SELF) == (gap < 0)
        n_self += code == SELF
    assert n_self > 5


def test_jitted_batched_collision_check_equals_numpy(rng):
    """The planner runs the capsule check jitted, vmapped and in float32 (component-wise code: collision.py's
    _segment_distance_xyz); on random postures of every platform, and with a box, its codes equal the float64
    NumPy check's, but for postures within 0.1 mm of a threshold, where float32 may round either way."""
    import jax
    import jax.numpy as jnp

    from armfleet.planning.collision import TABLE_Z, _pair_index
    from armfleet.robots import PLATFORMS

    box = Box(center=(0.45, 0.0, 0.25), half_extents=(0.05, 0.08, 0.05))
    i, j = _pair_index()
    seen = set()
    for name in PLATFORMS:
        robot = load(name)
        model = collision_model(robot)
        pts = np.stack([robot.joint_positions(q) for q in rng.uniform(robot.lower, robot.upper, (400, 7))])
        for boxes in ((), (box,)):
            want = posture_reasons(pts, model, boxes, np)
            check = jax.jit(jax.vmap(lambda p, b=boxes: posture_reasons(p, model, b, jnp)))
            got = np.asarray(check(jnp.asarray(pts, jnp.float32)))
            gap = segment_distance(pts[:, i], pts[:, i + 1], pts[:, j], pts[:, j + 1], np) - 2 * model.radius
            low = np.minimum(pts[:, :-1, 2], pts[:, 1:, 2]) - model.radius - TABLE_Z
            near = (np.abs(gap) < 1e-4).any(axis=1) | (np.abs(low) < 1e-4).any(axis=1)
            assert (got == want)[~near].all(), name
            seen.update(np.unique(want).tolist())
    assert {OK, TABLE, SELF, OBSTACLE} <= seen  # every code occurred, so each branch was compared


def test_posture_reasons_in_components_equal_the_stacked_form_bit_for_bit(rng):
    """posture_reasons_xyz (one capsule pair at a time, for XLA) gives posture_reasons' codes on the same
    points, exactly: in float64 NumPy and in float32 under jit, on random postures of every platform with no, one
    and two boxes (every code occurs)."""
    import jax
    import jax.numpy as jnp

    from armfleet.planning import posture_reasons_xyz, stack_models
    from armfleet.robots import PLATFORMS

    two = (Box(center=(0.45, 0.0, 0.25), half_extents=(0.05, 0.08, 0.05)),
           Box(center=(0.3, -0.2, 0.1), half_extents=(0.05, 0.05, 0.2)))
    xyz = lambda p: [[p[..., n, k] for k in range(3)] for n in range(9)]  # noqa: E731
    robots = [load(name) for name in PLATFORMS]
    models = [collision_model(robot) for robot in robots]
    pts = np.stack([[robot.joint_positions(q) for q in rng.uniform(robot.lower, robot.upper, (300, 7))]
                    for robot in robots])  # (4, 300, 9, 3)
    per_posture = stack_models([m for m in models for _ in range(pts.shape[1])])  # each posture's robot's model
    flat = jnp.asarray(pts.reshape(-1, 9, 3), jnp.float32)
    seen = set()
    for boxes in ((), two[:1], two):
        want = np.stack([posture_reasons(p, m, boxes, np) for p, m in zip(pts, models)])
        got = np.stack([posture_reasons_xyz(xyz(p), m, boxes, np) for p, m in zip(pts, models)])
        np.testing.assert_array_equal(got, want)
        stacked, parts = (jax.jit(jax.vmap(lambda p, m, f=f, b=boxes: f(p, m, b, jnp)))(flat, per_posture)
                          for f in (posture_reasons, lambda p, m, b, xp: posture_reasons_xyz(xyz(p), m, b, xp)))
        np.testing.assert_array_equal(np.asarray(parts), np.asarray(stacked))
        seen.update(np.unique(want).tolist())
    assert {OK, TABLE, SELF, OBSTACLE} <= seen


def test_straight_samples_are_the_two_waypoint_paths_samples(rng):
    """straight_samples writes out sample_path's interpolation of two waypoints: the same bits in float64 NumPy,
    and under jit in float32 the same to rounding (XLA's fused kernels round differently: the jitted and the
    eager sample_path differ in the last bit too), for a batch of motions (one of them standing still)."""
    import jax
    import jax.numpy as jnp

    from armfleet.planning.trajectory import sample_path, straight_samples

    t = TrajectoryConfig().dense_times()
    start, goal = rng.uniform(-2, 2, (2, 40, 7))
    goal[0] = start[0]  # a zero-length path
    want = np.stack([sample_path(np.stack([a, b]), t) for a, b in zip(start, goal)])
    np.testing.assert_array_equal(straight_samples(start, goal, t), want)
    s32, g32 = jnp.asarray(start, jnp.float32), jnp.asarray(goal, jnp.float32)
    want32 = jax.jit(jax.vmap(lambda a, b: sample_path(jnp.stack([a, b]), t, jnp)))(s32, g32)
    got32 = jax.jit(lambda a, b: straight_samples(a, b, t, jnp))(s32, g32)
    np.testing.assert_allclose(np.asarray(got32), np.asarray(want32), atol=5e-7, rtol=0)  # |q| <= 2: 2 ulp


def _margin(robot, path, boxes, cfg) -> float:
    """How close (metres) the motion along ``path``'s dense samples comes to a collision threshold: the smallest
    |capsule gap|, |height over the table| or |distance to a box - radius|."""
    from armfleet.planning.collision import TABLE_Z, _pair_index, segment_distance
    from armfleet.planning.trajectory import sample_path

    i, j = _pair_index()
    r = robot.link_radius
    pts = robot.joint_positions(sample_path(path, cfg.dense_times()))  # (K, 9, 3)
    gaps = [segment_distance(pts[:, i], pts[:, i + 1], pts[:, j], pts[:, j + 1], np) - 2 * r,
            np.minimum(pts[:, :-1, 2], pts[:, 1:, 2]) - r - TABLE_Z]
    u = np.linspace(0.0, 1.0, 9)[:, None]
    for box in boxes:
        samples = pts[:, :-1, None] + (pts[:, 1:] - pts[:, :-1])[:, :, None] * u  # (K, 8, 9, 3)
        outside = np.maximum(np.abs(samples - np.asarray(box.center)) - np.asarray(box.half_extents), 0.0)
        gaps.append(np.linalg.norm(outside, axis=-1) - r)
    return min(np.abs(g).min() for g in gaps)


def test_the_fleets_straight_check_equals_the_float64_path_check(rng):
    """The fleet's jitted, batched straight-motion check (float32, points in components) against check_path in
    float64 NumPy (the stacked frames), motion by motion, with and without a box: the same codes, but for
    motions whose dense samples pass within 0.1 mm of a collision threshold, where float32 may round either
    way; every code occurs."""
    from armfleet.planning import straight_check
    from armfleet.planning.collision import REASONS
    from armfleet.robots import make_fleet

    robots = make_fleet(("yumi", "gen3", "panda", "baxter"), 1, seed=2)
    goals = _spread_goals(robots, 45, rng)
    lower, upper = np.stack([r.lower for r in robots])[:, None], np.stack([r.upper for r in robots])[:, None]
    goals[:, 1::3] = rng.uniform(lower, upper, (len(robots), 15, 7))  # anywhere in range: table contacts too
    box = Box(center=(0.45, 0.0, 0.25), half_extents=(0.05, 0.08, 0.05))
    cfg = TrajectoryConfig()
    seen = set()
    for boxes in ((), (box,)):
        reason, _ = straight_check(robots, goals, boxes=boxes)
        for r, robot in enumerate(robots):
            args = (robot.kin_params(), collision_model(robot), robot.lower, robot.upper, robot.velocity, cfg,
                    boxes, np)
            for n in range(goals.shape[1]):
                path = np.stack([robot.home, goals[r, n]])
                want = check_path(path, *args)
                assert reason[r, n] == want or _margin(robot, path, boxes, cfg) < 1e-4, (robot.name, n, boxes)
                seen.add(REASONS[int(want)])
    every = {"ok", "joint_limits", "velocity_limit", "table_collision", "self_collision", "obstacle_collision"}
    assert every <= seen, seen
    # the boxes are an argument of the check's program, not its constants: a box elsewhere compiles nothing new
    from armfleet.planning.planner import _straight_chunk

    programs = _straight_chunk._cache_size()
    straight_check(robots, goals, boxes=(Box(center=(0.3, 0.2, 0.2), half_extents=(0.03, 0.03, 0.03)),))
    assert _straight_chunk._cache_size() == programs


def test_velocity_limit_is_checked():
    robot = load("gen3")
    goal = np.clip(robot.home + 2.5, robot.lower, robot.upper)
    args = (robot.kin_params(), collision_model(robot), robot.lower, robot.upper, robot.velocity)
    path = np.stack([robot.home, goal])
    fast = check_path(path, *args, TrajectoryConfig(duration=0.5))
    assert fast == 3  # velocity_limit


def test_rrt_goes_around_a_box_where_the_straight_path_collides():
    robot = load("panda")
    goal = robot.home.copy()
    goal[0] = 1.2  # swing the arm sideways
    cfg = TrajectoryConfig()
    mid = robot.fk(commands(np.stack([robot.home, goal]), cfg)[6])
    box = Box(center=tuple(mid), half_extents=(0.04, 0.04, 0.04))
    args = (robot.kin_params(), collision_model(robot), robot.lower, robot.upper, robot.velocity, cfg)
    assert check_path(np.stack([robot.home, goal]), *args, (box,), np) == OBSTACLE
    path = plan_rrt(robot, robot.home, goal, boxes=(box,), traj=cfg)
    assert len(path) > 2
    assert check_path(path, *args, (box,), np) == OK
    np.testing.assert_allclose(path[0], robot.home)
    np.testing.assert_allclose(path[-1], goal)
    # and through plan_fleet, the auto planner falls back to RRT
    traj, reason, used = plan_fleet([robot], goal[None, None], np.ones((1, 1), bool), boxes=(box,))
    assert reason[0, 0] == OK and used[0, 0] == 1
    np.testing.assert_allclose(traj[0, 0, -1], goal, atol=1e-9)
    traj, reason, used = plan_fleet([robot], goal[None, None], np.ones((1, 1), bool), boxes=(box,),
                                    planner="straight")
    assert reason[0, 0] == OBSTACLE


def _spread_goals(robots, n: int, rng) -> np.ndarray:
    """Goal postures (R, n, 7) across the joint ranges of ``robots``, every third drawn beyond them: every reason a
    dataset's straight check gives (limits, table and self collisions; datasets have no obstacles)."""
    lower, upper = np.stack([r.lower for r in robots]), np.stack([r.upper for r in robots])
    home = np.stack([r.home for r in robots])
    goals = home[:, None] + rng.uniform(-0.6, 0.6, (len(robots), n, 1)) * (upper - lower)[:, None]
    goals[:, ::3] = rng.uniform(1.5 * lower - 0.5 * upper, upper, (len(range(0, n, 3)), len(robots), 7)).swapaxes(0, 1)
    return goals


def _row_call(robots, idx, goals):
    """The jitted straight check with robot ``idx[b]`` in row b at goals (len(idx), C, 7): (motion, posture)
    codes, each (len(idx), C)."""
    import jax.numpy as jnp

    from armfleet.planning.collision import stack_models
    from armfleet.planning.planner import _box_values, _straight_chunk
    from armfleet.robots import stack_params

    f32 = lambda a: jnp.asarray(a[idx], jnp.float32)  # noqa: E731
    models = stack_models([collision_model(r) for r in robots])
    codes = _straight_chunk(
        type(stack_params(robots))(*(f32(f) for f in stack_params(robots))),
        type(models)(*(jnp.asarray(f[idx]) for f in models)),
        *(f32(np.stack([getattr(r, f) for r in robots])) for f in ("lower", "upper", "velocity", "home")),
        jnp.asarray(goals, jnp.float32), _box_values(()), TrajectoryConfig())
    return tuple(np.asarray(c) for c in codes)


def test_padding_the_goals_of_a_straight_check_changes_no_goals_codes():
    """plan_fleet pads a call of N <= 128 goals per robot to a power of two (at least 64) by repeating them (one
    program for many target counts): every goal's motion and posture codes are those of the unpadded call, over
    goal postures spread across the joint ranges (every reason a dataset's check gives: limits, table and self
    collisions; datasets have no obstacles)."""
    from armfleet.planning.collision import REASONS
    from armfleet.planning.planner import CHUNK, _goal_columns
    from armfleet.robots import make_fleet

    robots = make_fleet(("yumi", "gen3", "panda", "baxter"), 4, seed=5)
    assert len(robots) == CHUNK
    n = 37
    goals = _spread_goals(robots, n, np.random.default_rng(4))
    columns = np.arange(_goal_columns(n)) % n
    assert len(columns) == 64
    rows = np.arange(CHUNK)
    unpadded, padded = _row_call(robots, rows, goals), _row_call(robots, rows, goals[:, columns])
    for a, b in zip(unpadded, padded):
        np.testing.assert_array_equal(a, b[:, :n])
    seen = {REASONS[c] for codes in unpadded for c in np.unique(codes)}  # the motions' and postures'
    assert {"ok", "joint_limits", "velocity_limit", "table_collision", "self_collision"} <= seen, seen


def test_a_small_fleet_shares_its_goals_over_the_rows_of_one_call_with_the_same_codes():
    """A fleet of fewer than CHUNK robots (a reference robot and its 1,200 goals) has its goals shared out over
    the CHUNK rows of one call (planner._layout) instead of a row per robot repeated to fill the call: every pair
    is decided by exactly one row, and its motion and posture codes are those of the row-per-robot call (the
    layout before), for 1, 3 and 5 robots over goal postures spread across the joint ranges (every reason)."""
    from armfleet.planning import straight_check
    from armfleet.planning.collision import OK, REASONS
    from armfleet.planning.planner import CHUNK, _goal_columns, _layout
    from armfleet.robots import make_fleet

    for n_r in (1, 2, 3, 5, 15, 16, 17, 40):
        for n_t in (1, 7, 16, 60, 129, 1200):
            robot, goal, real = _layout(n_r, n_t)
            pairs = robot[:, None] * n_t + goal
            assert sorted(pairs[real]) == list(range(n_r * n_t)), (n_r, n_t)  # each pair once
            assert len(robot) <= max(n_r, CHUNK) and goal.shape[1] <= _goal_columns(n_t), (n_r, n_t)  # no wider
    fleet = make_fleet(("yumi", "gen3", "panda", "baxter"), 2, seed=5)
    rng = np.random.default_rng(4)
    n = 60
    seen = set()
    for n_r in (1, 3, 5):
        robots = fleet[:n_r]
        goals = _spread_goals(robots, n, rng)
        reason, goal_ok = straight_check(robots, goals)
        idx = np.arange(CHUNK) % n_r  # the layout before: robot i in row i, the rows repeated, every goal a row
        code, goal_code = _row_call(robots, idx, goals[idx][:, np.arange(_goal_columns(n)) % n])
        np.testing.assert_array_equal(reason, code[:n_r, :n])
        np.testing.assert_array_equal(goal_ok, goal_code[:n_r, :n] == OK)
        seen |= {REASONS[c] for c in np.unique(reason)}
    assert {"ok", "joint_limits", "velocity_limit", "table_collision", "self_collision"} <= seen, seen
