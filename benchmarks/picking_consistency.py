"""Are the picking motions consistent over the picking area? (the paper's condition for a smooth latent space)

For random grasp points in the picking area, pairs of targets closer than 5 mm should get nearly the same motion.
Prints, per robot, the largest difference (rad) between such pairs' last commands and how many pairs differ by
more than 0.5 rad (a switch of IK branch), with the pre-grasp IK started from the robot's own pre-grasp posture at
the area's centre (`armfleet.picking.ik.area_seed`, what `grasp_motion` does) and from home (the previous code).

Usage: python benchmarks/picking_consistency.py [--targets 1500] [--fleet 10]
"""

import argparse

import numpy as np
from scipy.spatial import cKDTree

import armfleet.picking.ik as ik
from armfleet.picking.robot import gripper_robots, picking_fleet, picking_robot
from armfleet.picking.scene import AREA_CENTER, AREA_HALF, GRASP_HEIGHT


def jumps(robot, grasps, pairs):
    q, ok = ik.grasp_motion(robot, grasps)
    both = ok[pairs[:, 0]] & ok[pairs[:, 1]]
    d = np.abs(q[pairs[both, 0], -1] - q[pairs[both, 1], -1]).max(axis=1)
    return d.max(), int((d > 0.5).sum()), int(both.sum()), float(ok.mean())


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--targets", type=int, default=1500)
    parser.add_argument("--fleet", type=int, default=10, help="the first N robots of the paper preset's fleet")
    args = parser.parse_args()
    xy = np.array(AREA_CENTER) + np.random.default_rng(0).uniform(-1, 1, (args.targets, 2)) * np.array(AREA_HALF)
    grasps = np.c_[xy, np.full(len(xy), GRASP_HEIGHT)]
    pairs = cKDTree(xy).query_pairs(0.005, output_type="ndarray")
    robots = [picking_robot(0.0, name="reference")] + gripper_robots()[:1] + gripper_robots()[2:]
    robots += picking_fleet(100)[:args.fleet]
    seed = ik.area_seed
    print(f"{args.targets} targets, {len(pairs)} pairs within 5 mm; per start: largest difference of the last "
          f"commands (rad), pairs over 0.5 rad / valid pairs, valid motions")
    for robot in robots:
        cells = []
        for name, start in (("area centre", seed), ("home", lambda r, cfg=None: r.home)):
            ik.area_seed = start
            big, n, valid, ok = jumps(robot, grasps, pairs)
            cells.append(f"{name}: {big:.2f}, {n}/{valid}, {ok:.1%}")
        ik.area_seed = seed
        print(f"{robot.name:22s} " + " | ".join(cells), flush=True)


if __name__ == "__main__":
    main()
