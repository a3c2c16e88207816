"""A user's own robot: URDF import, adaptation from 5 demonstrations, checked trajectories, MuJoCo playback."""

import json
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from conftest import cli_in_process, min_jerk_demo

from armfleet.errors import ConfigError, FileFormatError, NonFiniteError, ShapeError, UnitsError
from armfleet.robots import load

PANDA_HOME = load("panda").home


def modified_panda_urdf(path: Path) -> None:
    """The official Panda chain with links 8% longer (upper arm) / 5% shorter (forearm) and joint 7's axis
    tilted by 0.1 rad, written as a URDF with a fixed flange and a fixed tool joint."""
    nominal = load("panda")
    scale = np.array([1.0, 1.0, 1.08, 1.0, 0.95, 1.0, 1.0])
    axes = nominal.axes.copy()
    axes[6] = [np.sin(0.1), 0.0, np.cos(0.1)]
    lines = ['<?xml version="1.0"?>', '<robot name="my_panda">', '<link name="panda_link0"/>']
    parent = "panda_link0"
    for i in range(7):
        xyz = " ".join(repr(float(v)) for v in nominal.origin_xyz[i] * scale[i])
        rpy = " ".join(repr(float(v)) for v in nominal.origin_rpy[i])
        axis = " ".join(repr(float(v)) for v in axes[i])
        lines += [f'<link name="panda_link{i + 1}"/>',
                  f'<joint name="panda_joint{i + 1}" type="revolute"><parent link="{parent}"/>'
                  f'<child link="panda_link{i + 1}"/><origin xyz="{xyz}" rpy="{rpy}"/><axis xyz="{axis}"/>'
                  f'<limit lower="{nominal.lower[i]}" upper="{nominal.upper[i]}" effort="87" '
                  f'velocity="{nominal.velocity[i]}"/></joint>']
        parent = f"panda_link{i + 1}"
    lines += ['<link name="flange"/>', '<joint name="flange_joint" type="fixed"><parent link="panda_link7"/>'
              '<child link="flange"/><origin xyz="0 0 0.06" rpy="0 0 0"/></joint>',
              '<link name="tool"/>', '<joint name="tool_joint" type="fixed"><parent link="flange"/>'
              '<child link="tool"/><origin xyz="0 0 0.047" rpy="0 0 0.3"/></joint>', '</robot>']
    path.write_text("\n".join(lines))


class PinArm:
    """An independent FK and IK of the URDF (pinocchio, damped least squares)."""

    def __init__(self, urdf: Path):
        self.model = pin.buildModelFromUrdf(str(urdf))
        self.data = self.model.createData()
        self.tool = self.model.getFrameId("tool")

    def fk(self, q):
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, float))
        return self.data.oMf[self.tool].translation.copy()

    def ik(self, target, q0):
        q = np.array(q0, float)
        for _ in range(300):
            err = target - self.fk(q)
            if np.linalg.norm(err) < 1e-5:
                break
            pin.computeJointJacobians(self.model, self.data, q)
            jac = pin.getFrameJacobian(self.model, self.data, self.tool, pin.LOCAL_WORLD_ALIGNED)[:3]
            q += jac.T @ np.linalg.solve(jac @ jac.T + 1e-4 * np.eye(3), err) + 0.1 * (np.eye(7) - np.linalg.pinv(
                jac) @ jac) @ (q0 - q)
            q = np.clip(q, self.model.lowerPositionLimit, self.model.upperPositionLimit)
        return q


def my_goals(rng, n: int) -> np.ndarray:
    """``n`` goals (n, 3) m drawn uniformly within 8 / 10 / 6 cm of (0.45, 0, 0.25): where this arm is tested."""
    return np.array([0.45, 0.0, 0.25]) + rng.uniform(-1, 1, (n, 3)) * [0.08, 0.1, 0.06]


def no_adaptation_ends(model_dir: Path, robot_json: Path, arm: PinArm, goals) -> np.ndarray:
    """The no-adaptation reference's tool points (G, 3) m by pinocchio: the model's sub-policy through the
    reference robot's decoder (its VAE's), executed on this robot (:func:`armfleet.rollout.executed_commands`)."""
    import jax.numpy as jnp

    from armfleet.meta import decode_many
    from armfleet.policy.adapted import load_model
    from armfleet.policy.subpolicy import policy_mean
    from armfleet.robots import Robot
    from armfleet.rollout import box_features, executed_commands

    model = load_model(model_dir)
    alpha = np.asarray(policy_mean(model.policy, box_features(goals, model.box)))
    executed = executed_commands(Robot.load(robot_json),
                                 decode_many(jnp.asarray(model.vae["decoder"])[None], alpha)[0])
    return np.stack([arm.fk(q[-1]) for q in executed])


@pytest.fixture(scope="module")
def my_robot(tmp_path_factory):
    d = tmp_path_factory.mktemp("robot")
    modified_panda_urdf(d / "my_panda.urdf")
    # in this process (test_readme imports a URDF through the installed script)
    run = cli_in_process("robots", "import", d / "my_panda.urdf", "--base-link", "panda_link0", "--tip-link", "tool",
                         "--home", *map(str, PANDA_HOME), "--out", d / "robot.json")
    assert run.returncode == 0, run.stderr
    return d


def test_import_matches_pinocchio(my_robot, rng):
    from armfleet.robots import Robot

    robot = Robot.load(my_robot / "robot.json")
    arm = PinArm(my_robot / "my_panda.urdf")
    for q in rng.uniform(robot.lower, robot.upper, (50, 7)):
        np.testing.assert_allclose(robot.fk(q), arm.fk(q), atol=1e-9)
    assert robot.axes[6][0] == pytest.approx(np.sin(0.1))


def test_end_to_end_adapt_and_act(trained_model, my_robot, tmp_path, rng):
    arm = PinArm(my_robot / "my_panda.urdf")
    home = PANDA_HOME
    demo_goals = my_goals(rng, 5)
    demos = np.stack([min_jerk_demo(home, arm.ik(g, home)) for g in demo_goals])
    np.savez(tmp_path / "demos.npz", joints=demos, end_positions=np.stack([arm.fk(d[-1]) for d in demos]))
    # the CLI-trained model through the commands' main in this process, which has its adaptation's programs from
    # test_act's fixture (the installed script runs adapt, act and simulate in test_readme and test_wrong_description)
    run = cli_in_process("adapt", "--model", trained_model / "ours", "--robot", my_robot / "robot.json", "--demos",
                         tmp_path / "demos.npz", "--out", tmp_path / "adapted")
    assert run.returncode == 0, run.stderr[-2000:]
    summary = json.loads((tmp_path / "adapted" / "summary.json").read_text())
    assert len(summary["per_demo"]) == 5 and summary["end_spread_m"] > 0  # 20 samples of z differ
    goals = my_goals(rng, 20)
    np.savetxt(tmp_path / "goals.csv", goals, delimiter=",")
    # --max-error-cm 50: this test measures the reach itself (with pinocchio), so act must write every goal;
    # --no-refine: the adapted policy's own commands (act's end refinement, tested in test_act, would bend every
    # end onto its goal whatever the adaptation did)
    act = cli_in_process("act", "--policy", tmp_path / "adapted", "--goals", tmp_path / "goals.csv", "--out",
                         tmp_path / "traj.npz", "--max-error-cm", "50", "--no-refine")
    assert act.returncode == 0, act.stderr[-2000:]
    with np.load(tmp_path / "traj.npz") as npz:
        joints = npz["joints"]
        predicted = npz["predicted_end_positions"]
    assert joints.shape == (20, 14, 7)
    reached = np.stack([arm.fk(q[-1]) for q in joints])
    np.testing.assert_allclose(reached, predicted, atol=1e-9)  # our FK of the output == pinocchio's
    error = np.linalg.norm(reached - goals, axis=-1)
    # No-adaptation reference: the same sub-policy through the reference robot's decoder, executed on this arm.
    no_adapt = np.linalg.norm(no_adaptation_ends(trained_model / "ours", my_robot / "robot.json", arm, goals) - goals,
                              axis=-1)
    # Threshold: 6 cm mean and under a third of no-adaptation's error. The workspace box is 20 x 24 x 16 cm; the
    # model is small (40 robots, 1000 epochs at meta-batch 8) and this arm is off the training distribution (a
    # tilted axis no training robot has). One training of it is not stable: measured over 5 trainings on this
    # code (`python benchmarks/adapt_seeds.py`: meta-training seeds 0, 1, 2 on data seed 0; data seeds 1 and 2)
    # the adapted policy's own commands reached 1.41, 5.13, 1.87, 1.65 and 1.82 cm, no adaptation 21.6-21.7 cm
    # (an earlier release, before the centred initialisation: 5.24, 3.97, 2.49, 1.67, 1.73). The bar is what
    # every one of them does; a shipped model does better (test_readme, test_wrong_description). A broken
    # adaptation lands near no-adaptation.
    assert error.mean() < 0.06, (error.mean(), no_adapt.mean())
    assert error.mean() < no_adapt.mean() / 3, (error.mean(), no_adapt.mean())
    # MuJoCo plays all 20; the video holds the first few (rendering is what costs time here)
    sim = cli_in_process("simulate", "--robot", my_robot / "robot.json", "--trajectory", tmp_path / "traj.npz",
                         "--video", tmp_path / "play.gif")
    assert sim.returncode == 0, sim.stderr[-2000:]
    assert (tmp_path / "play.gif").read_bytes()[:3] == b"GIF" and (tmp_path / "play.png").exists()
    finals = np.array([[float(v) for v in line.split("[")[1].split("]")[0].split(",")]
                       for line in sim.stdout.splitlines() if line.startswith("trajectory")])
    np.testing.assert_allclose(finals, reached, atol=5e-3)  # MuJoCo tracks the commands to a few mm


#: the refusals, messages and files of robots import, adapt and act, checked through the CLI's main in this process
#: (conftest.cli_in_process), as test_end_to_end_adapt_and_act's flow is; a user's flow (adapt, act, simulate) goes
#: through the installed script in test_wrong_description and test_readme
_main = cli_in_process


def _one_line_error(run, needle):
    assert run.returncode == 2, run.stderr[-1500:]
    last = run.stderr.strip().splitlines()[-1]
    assert last.startswith("error: ") and needle in last, last
    assert "Traceback" not in run.stderr


def test_bad_urdfs(tmp_path):
    modified_panda_urdf(tmp_path / "ok.urdf")
    text = (tmp_path / "ok.urdf").read_text()
    (tmp_path / "prismatic.urdf").write_text(text.replace('name="panda_joint3" type="revolute"',
                                                          'name="panda_joint3" type="prismatic"'))
    (tmp_path / "broken.urdf").write_text(text[:200])
    out = tmp_path / "r.json"
    _one_line_error(_main("robots", "import", tmp_path / "prismatic.urdf", "--base-link", "panda_link0", "--tip-link",
                          "tool", "--out", out), "prismatic")
    _one_line_error(_main("robots", "import", tmp_path / "ok.urdf", "--base-link", "panda_link0", "--tip-link",
                          "panda_link6", "--out", out), "6 actuated joints")
    _one_line_error(_main("robots", "import", tmp_path / "ok.urdf", "--base-link", "panda_link0", "--tip-link",
                          "hand", "--out", out), "'hand'")
    _one_line_error(_main("robots", "import", tmp_path / "broken.urdf", "--base-link", "panda_link0", "--tip-link",
                          "tool", "--out", out), "cannot read URDF")
    assert not out.exists()


def test_bad_demonstrations(my_robot, tmp_path):
    from armfleet.data.demos import load_demos
    from armfleet.robots import Robot

    robot = Robot.load(my_robot / "robot.json")
    good = np.stack([min_jerk_demo(robot.home, robot.home + 0.2)] * 5)
    cases = {
        "joints6": (good[..., :6], ShapeError, "K x T x 7"),
        "nan": (np.where(np.arange(7) == 2, np.nan, good), NonFiniteError, "NaN"),
        "degrees": (np.rad2deg(good), UnitsError, "radians"),
        "far": (good + 1.0, ConfigError, "home"),
        "none": (good[:0], ConfigError, "from 1 to 100"),
        "many": (np.concatenate([good] * 21), ConfigError, "from 1 to 100"),
    }
    for name, (joints, kind, needle) in cases.items():
        np.savez(tmp_path / f"{name}.npz", joints=joints)
        with pytest.raises(kind, match=needle):
            load_demos(tmp_path / f"{name}.npz", robot)
    # measured end positions are the truth (a longer gripper): 5 cm off is kept, 20 cm cannot be a hardware change
    np.savez(tmp_path / "ends.npz", joints=good, end_positions=robot.fk(good[:, -1]) + 0.05)
    np.testing.assert_allclose(load_demos(tmp_path / "ends.npz", robot)[1], robot.fk(good[:, -1]) + 0.05)
    np.savez(tmp_path / "far.npz", joints=good, end_positions=robot.fk(good[:, -1]) + 0.2)
    with pytest.raises(ConfigError, match="more than a gripper or link change"):
        load_demos(tmp_path / "far.npz", robot)
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(FileFormatError, match="cannot read"):
        load_demos(tmp_path / "bad.npz", robot)
    np.savez(tmp_path / "long.npz", joints=np.stack([np.linspace(robot.home, robot.home + 0.2, 30)] * 5))
    with pytest.warns(UserWarning, match="resampled to 14"):
        joints, _ = load_demos(tmp_path / "long.npz", robot)
    assert joints.shape == (5, 14, 7)
    # csv and json formats
    rows = ["demo,step," + ",".join(f"q{i}" for i in range(1, 8))]
    rows += [f"{k},{t}," + ",".join(map(str, good[k, t])) for k in range(5) for t in range(14)]
    (tmp_path / "d.csv").write_text("\n".join(rows))
    np.testing.assert_allclose(load_demos(tmp_path / "d.csv", robot)[0], good)
    (tmp_path / "d.json").write_text(json.dumps({"joints": good.tolist()}))
    np.testing.assert_allclose(load_demos(tmp_path / "d.json", robot)[0], good)


def test_bad_inputs_to_adapt_and_act(trained_model, my_robot, tmp_path):
    from armfleet.robots import Robot

    robot = Robot.load(my_robot / "robot.json")
    np.savez(tmp_path / "deg.npz", joints=np.rad2deg(np.stack([min_jerk_demo(robot.home, robot.home + 0.2)] * 5)))
    _one_line_error(_main("adapt", "--model", trained_model / "ours", "--robot", my_robot / "robot.json", "--demos",
                          tmp_path / "deg.npz", "--out", tmp_path / "a"), "radians")
    (tmp_path / "v9").mkdir()
    (tmp_path / "v9" / "config.json").write_text('{"format": "armfleet-checkpoint", "format_version": 9}')
    arm = PinArm(my_robot / "my_panda.urdf")
    goals = np.array([[0.40, -0.08, 0.20], [0.52, 0.1, 0.3], [0.45, 0.0, 0.22], [0.38, 0.1, 0.28], [0.5, -0.1, 0.2]])
    np.savez(tmp_path / "ok.npz", joints=np.stack([min_jerk_demo(robot.home, arm.ik(g, robot.home)) for g in goals]))
    _one_line_error(_main("adapt", "--model", tmp_path / "v9", "--robot", my_robot / "robot.json", "--demos",
                          tmp_path / "ok.npz", "--out", tmp_path / "a"), "version 9")
    assert not (tmp_path / "a").exists()
    run = _main("adapt", "--model", trained_model / "ours", "--robot", my_robot / "robot.json", "--demos",
                tmp_path / "ok.npz", "--out", tmp_path / "a")
    assert run.returncode == 0, run.stderr[-1500:]
    run = _main("act", "--policy", tmp_path / "a", "--goals", "2.0,0,0.3", "--out", tmp_path / "t.npz")
    _one_line_error(run, "1 of 1 goals refused")
    assert "refused goal 0 [2, 0, 0.3]: out of reach" in run.stderr
    _one_line_error(_main("act", "--policy", tmp_path / "a", "--goals", "nan,0,0.3", "--out", tmp_path / "t.npz"),
                    "NaN")
    run = _main("act", "--policy", tmp_path / "a", "--goals", "0.52,0.1,0.2", "--duration", "0.05", "--out",
                tmp_path / "t.npz")
    _one_line_error(run, "1 of 1 goals refused")
    assert "velocity limit" in run.stderr
    assert not (tmp_path / "t.npz").exists()


def test_a_copied_model_works_without_the_original(trained_model, my_robot, tmp_path):
    """A meta-train output holds what adapt and act need (copies of its VAE and sub-policy): copied elsewhere,
    with the original and the training directories gone, it still adapts and acts."""
    import shutil

    first = tmp_path / "first"
    shutil.copytree(trained_model / "ours", first)
    assert (first / "vae" / "config.json").exists() and (first / "policy" / "config.json").exists()
    moved = tmp_path / "elsewhere" / "model"
    shutil.copytree(first, moved)
    shutil.rmtree(first)
    robot = json.loads((my_robot / "robot.json").read_text())
    home = np.asarray(robot["home"])
    arm = PinArm(my_robot / "my_panda.urdf")
    goals = np.array([[0.40, -0.08, 0.20], [0.52, 0.1, 0.3], [0.45, 0.0, 0.22], [0.38, 0.1, 0.28], [0.5, -0.1, 0.2]])
    np.savez(tmp_path / "demos.npz", joints=np.stack([min_jerk_demo(home, arm.ik(g, home)) for g in goals]))
    run = _main("adapt", "--model", moved, "--robot", my_robot / "robot.json", "--demos", tmp_path / "demos.npz",
                "--out", tmp_path / "adapted")
    assert run.returncode == 0, run.stderr[-1500:]
    act = _main("act", "--policy", tmp_path / "adapted", "--goals", "0.45,0,0.25", "--out", tmp_path / "t.json",
                "--max-error-cm", "50")
    assert act.returncode == 0, act.stderr[-1500:]
    assert json.loads((tmp_path / "t.json").read_text())["trajectories"][0]["goal_index"] == 0


def test_cross_validation_with_fewer_demonstrations(trained_model, my_robot, tmp_path):
    """adapt's cross-validated estimate leaves each demonstration out in turn: with 3 demonstrations it has 3
    misses, each the policy adapted to the other 2 (repeated to the encoder's 5) against that demonstration's
    measured end, all finite and positive, their mean the summary's figure and the one adapt prints; with one
    demonstration there is nothing to leave out, and adapt says nothing of it."""
    home = np.asarray(json.loads((my_robot / "robot.json").read_text())["home"])
    arm = PinArm(my_robot / "my_panda.urdf")
    goals = np.array([[0.40, -0.08, 0.20], [0.52, 0.1, 0.3], [0.45, 0.0, 0.22]])
    demos = np.stack([min_jerk_demo(home, arm.ik(g, home)) for g in goals])
    for k in (3, 1):
        ends = np.stack([arm.fk(d[-1]) for d in demos[:k]])
        np.savez(tmp_path / f"demos{k}.npz", joints=demos[:k], end_positions=ends)
        run = _main("adapt", "--model", trained_model / "ours", "--robot", my_robot / "robot.json", "--demos",
                    tmp_path / f"demos{k}.npz", "--out", tmp_path / f"adapted{k}")
        assert run.returncode == 0, run.stderr[-1500:]
        summary = json.loads((tmp_path / f"adapted{k}" / "summary.json").read_text())
        misses = [d.get("cv_end_error_m") for d in summary["per_demo"]]
        if k == 1:
            assert misses == [None] and "cv_end_error_m" not in summary and "cross-validated" not in run.stdout
            continue
        assert all(np.isfinite(m) and m > 0 for m in misses) and len(misses) == 3
        assert summary["cv_end_error_m"] == pytest.approx(np.mean(misses))
        assert f"missed by {100 * summary['cv_end_error_m']:.2f} cm on average (cross-validated" in run.stdout
