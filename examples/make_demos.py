"""Example inputs for `armfleet adapt`: a Panda whose forearm is 6% longer and whose last axis is tilted by
0.1 rad (a URDF), and 5 demonstrations recorded on it (here: made with armfleet's own IK and minimum-jerk timing,
standing in for kinesthetic teaching).

Usage: python examples/make_demos.py OUT_DIR   (writes my_panda.urdf, demos.npz, goals.csv)
"""

import sys
from pathlib import Path

import jax
import numpy as np

from armfleet.planning.trajectory import TrajectoryConfig, straight_commands
from armfleet.robots import inverse_kinematics, load
from armfleet.robots.importer import import_robot


def write_urdf(path: Path) -> None:
    nominal = load("panda")
    scale = np.array([1.0, 1.0, 1.0, 1.0, 1.06, 1.0, 1.0])
    axes = nominal.axes.copy()
    axes[6] = [np.sin(0.1), 0.0, np.cos(0.1)]
    f = lambda v: " ".join(repr(float(x)) for x in v)  # noqa: E731
    lines = ['<?xml version="1.0"?>', '<robot name="my_panda">', '<link name="panda_link0"/>']
    parent = "panda_link0"
    for i in range(7):
        lines += [f'<link name="panda_link{i + 1}"/>',
                  f'<joint name="panda_joint{i + 1}" type="revolute"><parent link="{parent}"/>'
                  f'<child link="panda_link{i + 1}"/><origin xyz="{f(nominal.origin_xyz[i] * scale[i])}" '
                  f'rpy="{f(nominal.origin_rpy[i])}"/><axis xyz="{f(axes[i])}"/><limit lower="{nominal.lower[i]}" '
                  f'upper="{nominal.upper[i]}" effort="87" velocity="{nominal.velocity[i]}"/></joint>']
        parent = f"panda_link{i + 1}"
    lines += ['<link name="tool"/>', '<joint name="tool_joint" type="fixed"><parent link="panda_link7"/>'
              '<child link="tool"/><origin xyz="0 0 0.107" rpy="0 0 0"/></joint>', "</robot>"]
    path.write_text("\n".join(lines) + "\n")


def main(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    write_urdf(out / "my_panda.urdf")
    robot = import_robot(out / "my_panda.urdf", base_link="panda_link0", tip_link="tool", home=load("panda").home)
    rng = np.random.default_rng(7)
    center, half = np.array([0.45, 0.0, 0.25]), np.array([0.08, 0.1, 0.06])
    demo_goals = center + rng.uniform(-1, 1, (5, 3)) * half
    q_goal = inverse_kinematics(robot, demo_goals, key=jax.random.PRNGKey(0))
    joints = straight_commands(robot.home, q_goal, TrajectoryConfig())
    np.savez(out / "demos.npz", joints=joints, end_positions=robot.fk(joints[:, -1]))
    np.savetxt(out / "goals.csv", center + rng.uniform(-1, 1, (4, 3)) * half, delimiter=",")
    print(f"wrote {out}/my_panda.urdf, demos.npz (5 x 14 x 7), goals.csv; home {robot.home.tolist()}")


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "my_robot"))
