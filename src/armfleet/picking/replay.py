"""Replay a pick written by the picking experiment (``pick.json``): ``armfleet simulate --pick``."""

from __future__ import annotations

import numpy as np

from armfleet.errors import FileFormatError
from armfleet.io import read_json
from armfleet.picking.robot import picking_robot
from armfleet.picking.scene import Scene
from armfleet.picking.sim import PickResult, PickSim
from armfleet.validate import check_joints


def replay_pick(path, *, video=None, overwrite: bool = False) -> PickResult:
    """Run the pick of ``path`` again in its scene; with ``video`` (.gif/.mp4) render it from a side view."""
    data = read_json(path, what="pick file")
    if data.get("format") != "armfleet-pick":
        raise FileFormatError(f"{str(path)!r} is not a pick file of `armfleet reproduce --experiment picking` "
                              "(its format field is not armfleet-pick)")
    try:
        scene = Scene.from_dict(data["scene"])
        robot = picking_robot(float(data["gripper_m"]))
        commands = check_joints(np.asarray(data["commands"], float), name="pick commands")
        lift = check_joints(np.asarray(data["lift"], float), name="pick lift posture")
    except (KeyError, TypeError, ValueError) as exc:
        raise FileFormatError(f"pick file {str(path)!r} is incomplete or malformed ({exc}): rewrite it with "
                              "armfleet reproduce --experiment picking") from exc
    if commands.shape != (14, 7) or lift.shape != (7,):
        raise FileFormatError(f"pick file {str(path)!r}: commands {commands.shape} and lift {lift.shape}, expected "
                              "(14, 7) and (7,)")
    if video is None:
        return PickSim(robot, scene).run(commands, lift)
    from armfleet.picking.report import pick_video

    return pick_video(robot, scene, commands, lift, video, overwrite=overwrite)
