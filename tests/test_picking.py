"""The picking experiment: the physical YuMi against its kinematic model and pinocchio, the simulator's ceiling
(scripted grasps), the image pipeline's determinism, and a tiny end-to-end run through the installed CLI."""

import json

import jax
import numpy as np
import pinocchio as pin
import pytest

from armfleet.picking import (
    TEST_GRIPPERS,
    PickSim,
    build_model,
    grasp_motion,
    lift_motion,
    picking_fleet,
    picking_robot,
    render_scenes,
    sample_scenes,
    wilson95,
)
from armfleet.picking.robot import FINGER_LENGTH, FINGER_ORIGIN_Z
from armfleet.robots.sim import _mujoco
from armfleet.robots.urdf import find_package_urdf
from conftest import cli_in_process, run_cli

YUMI_URDF = "rtbdata/xacro/yumi_description/urdf/yumi.urdf"


def _mjcf_tool(robot, qs):
    mujoco = _mujoco()
    model = build_model(robot)
    data = mujoco.MjData(model)
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "tool")
    out = []
    for q in qs:
        data.qpos[:7] = q
        mujoco.mj_kinematics(model, data)
        out.append(data.site_xpos[site].copy())
    return np.array(out)


def _pinocchio_tool(robot, qs, gripper):
    """The tool point by pinocchio on the official URDF: the right gripper's base frame, then along its z axis to
    the fingertips (finger joint origin + finger length + the gripper change), relative to the YuMi body."""
    model = pin.buildModelFromUrdf(str(find_package_urdf(YUMI_URDF)))
    data = model.createData()
    grip, body = model.getFrameId("gripper_r_base"), model.getFrameId("yumi_body")
    tip = pin.SE3(np.eye(3), np.array([0.0, 0.0, FINGER_ORIGIN_Z + FINGER_LENGTH + gripper]))
    out = []
    for q in qs:
        full = pin.neutral(model)
        for name, value in zip(robot.joint_names, q):
            full[model.joints[model.getJointId(name)].idx_q] = value
        pin.framesForwardKinematics(model, data, full)
        out.append((data.oMf[body].inverse() * data.oMf[grip] * tip).translation.copy())
    return np.array(out)


@pytest.mark.parametrize("gripper", TEST_GRIPPERS)
def test_mjcf_tool_point_is_the_kinematic_model_and_pinocchio(gripper, rng):
    robot = picking_robot(gripper)
    qs = rng.uniform(robot.lower, robot.upper, size=(50, 7))
    fk = robot.fk(qs)
    np.testing.assert_allclose(_mjcf_tool(robot, qs), fk, atol=1e-3, rtol=0)  # the 1 mm
    np.testing.assert_allclose(_pinocchio_tool(robot, qs, gripper), fk - robot.base_xyz, atol=1e-6, rtol=0)


def test_mjcf_of_a_link_scaled_variant_follows_its_description(rng):
    robot = picking_fleet(3)[2]
    qs = rng.uniform(robot.lower, robot.upper, size=(20, 7))
    np.testing.assert_allclose(_mjcf_tool(robot, qs), robot.fk(qs), atol=1e-3, rtol=0)
    assert not np.allclose(robot.fk(qs), picking_robot(0.0).fk(qs), atol=1e-3)  # the variant is another robot


def test_a_longer_gripper_is_a_new_robot():
    """Same grasp points, other joint trajectories: the meta-learner has something to adapt."""
    scenes = sample_scenes(jax.random.PRNGKey(11), 10)
    grasps = np.array([s.grasp_point for s in scenes])
    q0, ok0 = grasp_motion(picking_robot(0.0), grasps)
    q2, ok2 = grasp_motion(picking_robot(0.02), grasps)
    assert ok0.all() and ok2.all()
    assert np.abs(q2[:, -1] - q0[:, -1]).max() > 0.02
    np.testing.assert_allclose(picking_robot(0.02).fk(q2[:, -1]), grasps, atol=1e-3)


def test_grasp_motions_are_consistent_over_the_picking_area():
    """One IK branch over the whole area (the paper's consistent trajectories): targets within 5 mm get last
    commands within 0.1 rad, for the reference and every test gripper. Started from home instead (the previous
    code), the reference YuMi's solutions switched branch across y = -0.12 m (the first joint +0.8 rad on one
    side, -0.9 on the other): the largest such difference was 2.2, 2.2 and 2.1 rad for the -1, 0 and +1 cm
    grippers (0.03 rad for +2 cm)."""
    from scipy.spatial import cKDTree

    from armfleet.picking.scene import AREA_CENTER, AREA_HALF, GRASP_HEIGHT

    xy = np.array(AREA_CENTER) + np.random.default_rng(3).uniform(-1, 1, (400, 2)) * np.array(AREA_HALF)
    pairs = cKDTree(xy).query_pairs(0.005, output_type="ndarray")
    assert len(pairs) > 50
    grasps = np.c_[xy, np.full(len(xy), GRASP_HEIGHT)]
    for gripper in TEST_GRIPPERS:
        # in two calls of 200 (a target's motion depends on it alone): both run in pose_ik's chunks of 64 rows,
        # the tiny picking run's program, where one call of 400 compiled a program of its own (3.4 s on 2 cores)
        robot = picking_robot(gripper)
        q, ok = (np.concatenate(parts) for parts in zip(*(grasp_motion(robot, g) for g in np.split(grasps, 2))))
        assert ok.all()
        jump = np.abs(q[pairs[:, 0], -1] - q[pairs[:, 1], -1]).max(axis=1)
        assert jump.max() < 0.1, (gripper, jump.max())


def test_padding_a_small_ik_batch_changes_no_rows_bits():
    """pose_ik runs a call of n <= 256 targets in chunks of 64 rows (8 where n <= 8), the last one padded (fewer
    programs to compile): every row is the one the solver gives for the whole unpadded batch, bit for bit (70
    targets: a chunk of 64, then 6 rows and 58 of padding)."""
    from armfleet.picking.ik import CHUNK_ROWS, PoseIKConfig, _chunk, _pose_batch, pose_ik
    from armfleet.robots.ik import stack_params

    assert _chunk(70) == CHUNK_ROWS == 64
    robot = picking_robot(0.01)
    targets = np.array([s.grasp_point for s in sample_scenes(jax.random.PRNGKey(5), 70)]) + [0, 0, 0.04]
    q0 = robot.home + np.random.default_rng(0).uniform(-0.1, 0.1, (70, 7))
    params = jax.tree_util.tree_map(lambda a: a[0], stack_params([robot]))
    limits = [np.float32(getattr(robot, f)) for f in ("home", "lower", "upper")]
    unpadded = _pose_batch(params, np.float32(targets), np.float32(q0), *limits, PoseIKConfig())[0]
    np.testing.assert_array_equal(pose_ik(robot, targets, q0)[0], np.asarray(unpadded, np.float64))


def test_scripted_grasps_from_true_poses_succeed():
    """The simulator's ceiling: the true robot's own motion to the true grasp point picks the target in >= 99% of
    the scenes (the issue's bar), over 4 grippers x 25 scenes, so failures of a policy measure the policy."""
    scenes = sample_scenes(jax.random.PRNGKey(2024), 25)
    grasps = np.array([s.grasp_point for s in scenes])
    results = []
    for gripper in TEST_GRIPPERS:
        robot = picking_robot(gripper)
        commands, ok = grasp_motion(robot, grasps)
        assert ok.all()
        lifts = lift_motion(picking_robot(0.0), commands[:, -1])
        results += [PickSim(robot, s).run(commands[i], lifts[i]) for i, s in enumerate(scenes)]
    assert np.mean([r.success for r in results]) >= 0.99
    assert max(r.grasp_error for r in results) < 2e-3


def test_the_controller_keeps_the_reference_timing_and_slows_only_fast_segments():
    """The speed limit leaves the reference motion's 0.2 s segments as they are (it peaks at 0.20 m/s) and
    stretches a segment whose tool point travels 8 cm (the pre-grasp pose to the grasp in one step) to 8 cm /
    MAX_TCP_SPEED."""
    from armfleet.picking.sim import MAX_TCP_SPEED, SEGMENT, segment_times

    robot = picking_robot(0.0)
    scenes = sample_scenes(jax.random.PRNGKey(11), 20)
    commands, ok = grasp_motion(robot, np.array([s.grasp_point for s in scenes]))
    for q in commands[ok]:
        path = np.concatenate([robot.home[None], q])
        np.testing.assert_allclose(np.diff(segment_times(robot, path)), SEGMENT, rtol=0.02)
    top, bottom = commands[0, -5].copy(), commands[0, -1]
    jump = np.stack([robot.home, top, bottom])
    dist = np.linalg.norm(robot.fk(bottom) - robot.fk(top))
    assert dist > 0.07
    assert np.diff(segment_times(robot, jump))[1] == pytest.approx(max(SEGMENT, dist / MAX_TCP_SPEED))


def test_the_unadapted_motion_fails_on_a_longer_gripper():
    """The task tests adaptation: the nominal gripper's motion on the +2 cm gripper drives the fingers into the
    table (the collision stop), and on the -1 cm gripper grasps 1 cm too high."""
    scenes = sample_scenes(jax.random.PRNGKey(7), 6)
    grasps = np.array([s.grasp_point for s in scenes])
    nominal = picking_robot(0.0)
    commands, _ = grasp_motion(nominal, grasps)
    lifts = lift_motion(nominal, commands[:, -1])
    longer = [PickSim(picking_robot(0.02), s).run(commands[i], lifts[i]) for i, s in enumerate(scenes)]
    assert all(r.collision and not r.success for r in longer)
    np.testing.assert_allclose(picking_robot(-0.01).fk(commands[:, -1])[:, 2] - grasps[:, 2], 0.01, atol=1e-3)


def test_the_cnn_starts_with_no_weakly_typed_parameter():
    """init_cnn's leaves are strongly typed: a weak log_std (from a Python float) made the CNN's jitted training
    step compile three times, the first update returning the leaf strongly typed, then Adam's moments following.
    (train_supervised's EM start is set float32 likewise; it is not run here.)"""
    from armfleet.picking.cnn import init_cnn

    leaves = jax.tree_util.tree_leaves(init_cnn(jax.random.PRNGKey(0)))
    assert leaves and not any(jax.typeof(x).weak_type for x in leaves)


def test_images_are_deterministic_for_a_seed():
    robot = picking_robot(0.0)
    a = render_scenes(robot, sample_scenes(jax.random.PRNGKey(3), 3))
    b = render_scenes(robot, sample_scenes(jax.random.PRNGKey(3), 3))
    c = render_scenes(robot, sample_scenes(jax.random.PRNGKey(4), 3))
    assert a.shape == (3, 92, 184, 3) and a.dtype == np.uint8
    np.testing.assert_array_equal(a, b)
    assert np.abs(a.astype(int) - c).mean() > 1.0
    # the red target is in view: some pixels are strongly red in every image
    red = (a[..., 0] > 120) & (a[..., 1] < 60) & (a[..., 2] < 60)
    assert red.reshape(3, -1).sum(axis=1).min() >= 10


@pytest.mark.parametrize("k,n", [(0, 10), (190, 200), (37, 40), (200, 200)])
def test_wilson_interval_is_the_score_test_inversion(k, n):
    """The Wilson interval is the set of p that the score test |k/n - p| <= z sqrt(p (1 - p) / n) accepts:
    found here by root finding, independently of the closed form."""
    from scipy import optimize, stats

    z, phat = stats.norm.ppf(0.975), k / n
    g = lambda p: abs(phat - p) - z * np.sqrt(p * (1 - p) / n)  # noqa: E731
    lo = 0.0 if k == 0 else optimize.brentq(g, 1e-12, phat - 1e-12)
    hi = 1.0 if k == n else optimize.brentq(g, phat + 1e-12, 1 - 1e-12)
    np.testing.assert_allclose(wilson95(k, n), (lo, hi), atol=1e-9)


def test_wilson_interval_holds_its_rate_at_the_ends():
    """0 of n and n of n: the interval's end is the rate itself, exactly (the success figure draws rate - lo and
    hi - rate as error bars, which must not be negative; 0 of 200 picks once stopped a paper run there)."""
    for n in range(1, 1001):
        assert wilson95(0, n)[0] == 0.0 and wilson95(n, n)[1] == 1.0


def test_success_intervals_stay_inside_zero_and_one():
    """Per-seed rates of 73, 97 and 96% (MAML at +2 cm on the committed run) have a t interval across the seeds
    of 57-115%: a rate's interval is reported inside [0, 1], the pooled Wilson one too."""
    from armfleet.picking.experiment import PRESETS, results_table

    picks = [[{"success": i < k, "grasp_error": 0.01, "collision": False} for i in range(200)]
             for k in (146, 194, 192)]
    ev = {"gripper_m": 0.02, "rows": [{"method": "maml", "seed": s, "picks": p} for s, p in enumerate(picks)]}
    r = results_table(PRESETS["paper"], [ev])["+2 cm"]["maml"]
    assert 0 <= r["seed_ci95"][0] < r["seed_mean"] < r["seed_ci95"][1] == 1.0
    assert 0 <= r["wilson95"][0] < r["success"] < r["wilson95"][1] <= 1


def test_restart_selection_takes_the_lowest_training_loss_per_seed():
    from armfleet.picking.experiment import restart_keys, select_restarts

    np.testing.assert_array_equal(select_restarts([3.0, 1.0, 2.0, 0.5, 5.0, 4.0], seeds=2, restarts=3), [1, 3])
    keys = restart_keys(jax.random.PRNGKey(0), 2, 3)
    assert len({tuple(np.asarray(k).tolist()) for k in keys}) == 6  # every training draws its own bits
    # restart 0 of every seed is the run a config without restarts trains
    np.testing.assert_array_equal(restart_keys(jax.random.PRNGKey(0), 2, 1), keys[::3])


def test_a_run_config_written_before_a_setting_existed_reads_as_it_ran():
    """config_from_dict: a picking run's config.json from before ``standardize_latents`` and ``centred_init``
    existed opens with the values it ran with (none standardised; the plain initialisation, as the presets keep),
    not the new defaults; an unknown setting is refused."""
    import dataclasses

    from armfleet.errors import ConfigError
    from armfleet.meta import TrainConfig
    from armfleet.picking.experiment import PRESETS, config_dict, config_from_dict

    assert TrainConfig().centred_init and not any(c.train.centred_init for c in PRESETS.values())
    old = config_dict(PRESETS["paper"])
    del old["standardize_latents"], old["train"]["centred_init"]
    assert config_from_dict(old) == dataclasses.replace(PRESETS["paper"], standardize_latents=())
    with pytest.raises(ConfigError, match="unknown TrainConfig setting"):
        config_from_dict({**old, "train": {**old["train"], "warmup": 3}})


def test_meta_latents_standardise_the_fleet_and_map_every_split_alike():
    """The meta-learners' inputs: the fleet's training latents get mean 0 and spread 1 per component, and the
    evaluation and demonstration latents the same affine map (a scene seen in two splits gets one input); latents
    beyond ``fleet_targets`` do not move the map; a constant component stays finite; for a method not named,
    nothing changes."""
    import dataclasses

    from armfleet.picking.experiment import PRESETS, meta_latents

    cfg = dataclasses.replace(PRESETS["tiny"], fleet_targets=40, standardize_latents=("ours",))
    rng = np.random.default_rng(0)
    train = rng.normal(size=(60, 6)) * [0.3, 1.4, 1, 1, 1, 0.5] + [4.8, -0.8, 0, 1, 2, 3]
    train[:, 3] = 1.0  # a constant component
    lat = {"train": train, "eval": train[[5, 7]], "demo": train[[45]]}
    seen = meta_latents(cfg, lat, "ours")
    fleet = seen["train"][:40]
    np.testing.assert_allclose(fleet.mean(axis=0), 0, atol=1e-5)
    np.testing.assert_allclose(np.delete(fleet.std(axis=0), 3), 1, atol=1e-5)
    assert np.all(np.isfinite(seen["train"]))
    np.testing.assert_array_equal(seen["eval"], seen["train"][[5, 7]])
    np.testing.assert_array_equal(seen["demo"], seen["train"][[45]])
    moved = meta_latents(cfg, {**lat, "train": np.concatenate([train[:40], train[40:] + 100])}, "ours")
    np.testing.assert_array_equal(moved["eval"], seen["eval"])
    off = meta_latents(cfg, lat, "maml")  # a method not in standardize_latents
    assert all(off[k] is lat[k] for k in lat)


def test_tiny_picking_run_end_to_end(tmp_path):
    out = tmp_path / "pick"
    run = run_cli("reproduce", "--experiment", "picking", "--preset", "tiny", "--out", out)
    assert "picking success" in run.stdout
    results = json.loads((out / "results.json").read_text())
    assert results["experiment"] == "picking" and results["preset"] == "tiny"
    assert list(results["grippers"]) == ["-1 cm", "+0 cm", "+1 cm", "+2 cm"]
    for g in results["grippers"].values():
        assert set(g) == {"ours", "no_adaptation", "scripted"}
        for r in g.values():
            assert 0 <= r["wilson95"][0] <= r["success"] <= r["wilson95"][1] <= 1
            assert r["picks"] == results["config"]["eval_scenes"] * (results["config"]["seeds"]
                                                                     if r is g["ours"] else 1)
        assert g["scripted"]["success"] == 1.0  # the ceiling, as the test above measures it
    for name in ("success.png", "frames.png", "pick.gif", "pick.png", "report.md", "pick.json"):
        assert (out / name).stat().st_size > 0, name
    assert "smoke test" in (out / "report.md").read_text()
    # an analysis opens the run as it was configured
    from armfleet.picking.experiment import PRESETS, config_dict, config_from_dict, open_run

    cfg, data, _, _, latents = open_run(out)
    assert cfg == PRESETS["tiny"] and latents["eval"].shape == (cfg.eval_scenes, 6)
    assert all(config_from_dict(config_dict(c)) == c for c in PRESETS.values())
    # resumed: every stage is loaded, the results are the same
    again = cli_in_process("reproduce", "--experiment", "picking", "--preset", "tiny", "--out", out)  # in this process
    assert again.returncode == 0, again.stderr[-2000:]
    assert json.loads((out / "results.json").read_text())["grippers"] == results["grippers"]
    assert "meta-trained" not in again.stderr
    replay = cli_in_process("simulate", "--pick", out / "pick.json")
    assert replay.returncode == 0, replay.stderr[-2000:]
    expected = json.loads((out / "pick.json").read_text())["success"]
    assert replay.stdout.startswith("picked" if expected else "missed")


def test_picking_refuses_reaching_options(tmp_path):
    run = cli_in_process("reproduce", "--experiment", "picking", "--scenarios", "a", "--out", tmp_path / "x")
    assert run.returncode == 2 and "--scenarios is an option of the reaching experiment" in run.stderr
    assert "Traceback" not in run.stderr and not (tmp_path / "x").exists()
