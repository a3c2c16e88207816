"""Adapting a model to arms no training saw, measured by an independent kinematics library (pinocchio).

Three arms, each a URDF: the official Panda with its links scaled (upper arm +6%, forearm -5%, tool +3%), the
official Kinova Gen3 scaled likewise, and the UFactory xArm7 (another maker, not in the training fleet). For each:
5 demonstrations from the arm's home to goals in the model's workspace (joint targets by pinocchio's damped least
squares, minimum-jerk profiles, end positions by pinocchio's FK), ``adapt_robot``, then ``plan_actions`` for 40
held-out goals, and the reach of the written commands by pinocchio's FK: the adapted policy's own commands
(``refine=False``) and act's default, whose end refinement uses the robot description. Repeated over ``--draws``
draws of the demonstrations (the model is fixed: the spread is over demonstration sets, not trainings).

Usage: python benchmarks/own_robots.py [--model paper-b-blr] [--draws 3]
"""

import argparse
import tempfile
from pathlib import Path

import jax
import numpy as np
import pinocchio as pin

from armfleet.policy.act import ActConfig, plan_actions
from armfleet.policy.adapted import AdaptedPolicy, adapt_robot, load_model
from armfleet.robots import load, scaled
from armfleet.robots.importer import import_robot
from armfleet.robots.urdf import find_package_urdf

XARM = "cmeel.prefix/share/example-robot-data/robots/xarm_description/urdf/xarm7.urdf"


class PinArm:
    """FK and IK of a URDF's chain by pinocchio (the tool frame ``tip``), in the frame of ``base``."""

    def __init__(self, urdf, joints, base, tip):
        self.model = pin.buildModelFromUrdf(str(urdf))
        self.data = self.model.createData()
        self.tip, self.base = self.model.getFrameId(tip), self.model.getFrameId(base)
        self.idx = [self.model.joints[self.model.getJointId(j)].idx_q for j in joints]

    def _full(self, q):
        full = pin.neutral(self.model)
        full[self.idx] = q
        return full

    def fk(self, q):
        pin.framesForwardKinematics(self.model, self.data, self._full(q))
        return (self.data.oMf[self.base].inverse() * self.data.oMf[self.tip]).translation.copy()

    def ik(self, target, q0, lower, upper):
        q = np.array(q0, float)
        for _ in range(500):
            err = target - self.fk(q)
            if np.linalg.norm(err) < 1e-6:
                break
            full = self._full(q)
            pin.computeJointJacobians(self.model, self.data, full)
            pin.framesForwardKinematics(self.model, self.data, full)
            jac = pin.getFrameJacobian(self.model, self.data, self.tip, pin.LOCAL_WORLD_ALIGNED)[:3, self.idx]
            jac = self.data.oMf[self.base].rotation.T @ jac
            q = np.clip(q + jac.T @ np.linalg.solve(jac @ jac.T + 1e-4 * np.eye(3), err)
                        + 0.05 * (np.eye(7) - np.linalg.pinv(jac) @ jac) @ (q0 - q), lower, upper)
        return q


def min_jerk(home, goal):
    s = np.arange(1, 15) / 14
    return home + (s**3 * (10 - 15 * s + 6 * s * s))[:, None] * (goal - home)


def arms(tmp: Path):
    out = []
    for platform in ("panda", "gen3"):
        robot = scaled(load(platform), [1, 1, 1.06, 1, 0.95, 1, 1, 1.03], name=f"{platform}-scaled")
        robot.to_urdf(tmp / f"{platform}.urdf")
        out.append((f"official {platform} URDF, links scaled", robot,
                    PinArm(tmp / f"{platform}.urdf", robot.joint_names, "world", robot.tip_link)))
    urdf = find_package_urdf(XARM)
    xarm = import_robot(urdf, base_link="link_base", tip_link="link7")
    arm = PinArm(urdf, xarm.joint_names, "link_base", "link7")
    # its home: the mid-range posture moved to reach the middle of the workspace (a user's "ready" pose)
    home = arm.ik(np.array([0.45, 0.0, 0.25]), np.zeros(7), xarm.lower, xarm.upper)
    out.append(("UFactory xArm7 (another maker)", xarm.replace(home=home), arm))
    return out


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--model", default="paper-b-blr")
    parser.add_argument("--draws", type=int, default=3)
    args = parser.parse_args()
    model = load_model(args.model)
    center, half = model.box
    goals = center + np.array(jax.random.uniform(jax.random.PRNGKey(100), (40, 3), minval=-1, maxval=1)) * half
    with tempfile.TemporaryDirectory() as tmp:
        for label, robot, arm in arms(Path(tmp)):
            reach, refined, refused, cv, spread = [], [], [], [], []
            for draw in range(args.draws):
                key = jax.random.PRNGKey(draw)
                demo_goals = center + np.array(jax.random.uniform(key, (5, 3), minval=-1, maxval=1)) * half * 0.8
                demos = np.stack([min_jerk(robot.home, arm.ik(g, robot.home, robot.lower, robot.upper))
                                  for g in demo_goals])
                ends = np.stack([arm.fk(d[-1]) for d in demos])
                states, summary, fitted = adapt_robot(model, robot, demos, ends, key=key)
                cv.append(100 * summary["cv_end_error_m"])
                spread.append(100 * summary["end_spread_m"])
                policy = AdaptedPolicy(fitted, model.method, model.params, states, model.policy, model.box)
                for out, refine in ((reach, False), (refined, True)):
                    plan = plan_actions(policy, goals, ActConfig(max_error=10.0, refine=refine))
                    reached = np.stack([arm.fk(c[-1]) for c in plan.commands])
                    out.append(np.linalg.norm(reached - goals, axis=-1).mean())
                refused.append(len(plan_actions(policy, goals).refused))  # act's default checks
            reach, refined = 100 * np.array(reach), 100 * np.array(refined)
            print(f"{label}: the adapted policy reaches {reach.mean():.2f} cm mean over {args.draws} draws of 5 "
                  f"demonstrations (draws {' / '.join(f'{r:.2f}' for r in reach)}), 40 held-out goals measured by "
                  f"pinocchio; with act's end refinement {refined.mean():.3f} cm; act's default checks refuse "
                  f"{' / '.join(map(str, refused))} of the 40 (refined); adapt's cross-validated estimate (each "
                  f"demonstration from the other 4) {np.mean(cv):.2f} cm (draws {' / '.join(f'{c:.2f}' for c in cv)}), "
                  f"the sampled policies' end spread {np.mean(spread):.2f} cm")


if __name__ == "__main__":
    main()
