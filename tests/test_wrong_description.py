"""The use case the method exists for: the robot description is wrong (the real tool is 2 cm longer and one link
5% longer than the URDF says) and only demonstrations recorded on the real robot tell the truth."""

import json

import jax
import numpy as np
import pinocchio as pin
import pytest
from conftest import SHIPPED_MODEL, cli_in_process, min_jerk_demo, run_cli

from armfleet.robots import load, solve_ik
from armfleet.robots.calibrate import calibrate_tool

BOX = (np.array([0.45, 0.0, 0.25]), np.array([0.10, 0.12, 0.08]))


def real_panda():
    """The nominal Panda with a tool 2 cm longer (along the tool axis) and link 4's origin 5% farther."""
    nominal = load("panda")
    origin = nominal.origin_xyz.copy()
    origin[4] *= 1.05
    tip = nominal.tip_xyz + 0.02 * nominal.tip_xyz / np.linalg.norm(nominal.tip_xyz)
    return nominal, nominal.replace(origin_xyz=origin, tip_xyz=tip, name="real_panda")


class Pin:
    def __init__(self, robot, path):
        robot.to_urdf(path)
        self.model = pin.buildModelFromUrdf(str(path))
        self.data = self.model.createData()
        self.tool = self.model.getFrameId(robot.tip_link)

    def fk(self, q):
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, float))
        return self.data.oMf[self.tool].translation.copy()


def test_tool_calibration_recovers_a_pure_gripper_change(rng):
    nominal = load("panda")
    longer = nominal.replace(tip_xyz=nominal.tip_xyz + [0.0, 0.0, 0.02])
    q = rng.uniform(nominal.lower, nominal.upper, (5, 7))
    cal = calibrate_tool(nominal, q, longer.fk(q))
    np.testing.assert_allclose(cal.robot.fk(q), longer.fk(q), atol=1e-9)
    assert cal.before.min() > 0.019 and cal.after.max() < 1e-9


@SHIPPED_MODEL
def test_adapt_follows_the_demonstrations_not_the_description(tmp_path):
    nominal, real = real_panda()
    arm = Pin(real, tmp_path / "real.urdf")
    nominal.save(tmp_path / "robot.json")
    key = jax.random.PRNGKey(7)
    demo_goals = BOX[0] + np.array(jax.random.uniform(key, (5, 3), minval=-1, maxval=1)) * BOX[1] * 0.8
    q_real, err = solve_ik([real], demo_goals, key=key)
    assert err.max() < 1e-3
    demos = np.stack([min_jerk_demo(real.home, q) for q in q_real[0]])
    measured = np.stack([arm.fk(d[-1]) for d in demos])  # what a tracker on the real robot records
    np.savez(tmp_path / "demos.npz", joints=demos, end_positions=measured)
    adapt = run_cli("adapt", "--model", "paper-b-blr", "--robot", tmp_path / "robot.json", "--demos",
                    tmp_path / "demos.npz", "--out", tmp_path / "adapted")
    assert "differ from the robot description's FK" in adapt.stderr
    summary = json.loads((tmp_path / "adapted" / "summary.json").read_text())
    assert np.mean(summary["description"]["discrepancy_m"]) > 0.015
    goals = BOX[0] + np.array(jax.random.uniform(jax.random.PRNGKey(8), (40, 3), minval=-1, maxval=1)) * BOX[1]
    np.save(tmp_path / "goals.npy", goals)
    run_cli("act", "--policy", tmp_path / "adapted", "--goals", tmp_path / "goals.npy", "--out", tmp_path / "t.npz",
            "--max-error-cm", "100")
    with np.load(tmp_path / "t.npz") as npz:
        joints, predicted = npz["joints"], npz["predicted_end_positions"]
    reached = np.stack([arm.fk(q[-1]) for q in joints])  # pinocchio on the real robot
    adapted = np.linalg.norm(reached - goals, axis=-1)
    # the engineer without demonstrations: IK on the (wrong) description, executed on the real robot
    q_nominal, _ = solve_ik([nominal], goals, key=key)
    ik_nominal = np.linalg.norm(np.stack([arm.fk(q) for q in q_nominal[0]]) - goals, axis=-1)
    print(f"true reach over 40 goals: adapted {100 * adapted.mean():.2f} cm, IK on the description "
          f"{100 * ik_nominal.mean():.2f} cm")
    assert adapted.mean() < ik_nominal.mean()
    # adapt's cross-validated estimate (each demonstration's end predicted by the policy adapted to the other 4)
    # is of the policy's own reach, act without the end refinement: measured with this model over 5 draws of
    # demonstrations (benchmarks/wrong_description.py) it was 0.77-1.62 cm where that reach was 0.74-0.83 cm, so
    # within a factor of 0.5-2.5 of it; the sample spread, the only figure adapt gave before, is no estimate of it
    assert "cross-validated" in adapt.stdout
    per_demo = [d["cv_end_error_m"] for d in summary["per_demo"]]
    assert summary["cv_end_error_m"] == pytest.approx(np.mean(per_demo))
    # the same policy's own reach, in this process (act above ran the installed script)
    raw_act = cli_in_process("act", "--policy", tmp_path / "adapted", "--goals", tmp_path / "goals.npy", "--out",
                             tmp_path / "raw.npz", "--max-error-cm", "100", "--no-refine")
    assert raw_act.returncode == 0, raw_act.stderr[-2000:]
    with np.load(tmp_path / "raw.npz") as npz:
        raw = np.linalg.norm(np.stack([arm.fk(q[-1]) for q in npz["joints"]]) - goals, axis=-1).mean()
    print(f"adapt's cross-validated estimate {100 * summary['cv_end_error_m']:.2f} cm, the policy's true reach "
          f"without the refinement {100 * raw:.2f} cm")
    assert 0.5 * raw <= summary["cv_end_error_m"] <= 2.5 * raw
    # act's predictions use the calibrated tool point: they track the real robot better than the description does
    assert np.abs(np.linalg.norm(predicted - reached, axis=-1)).mean() < np.linalg.norm(
        nominal.fk(joints[:, -1]) - reached, axis=-1).mean()
