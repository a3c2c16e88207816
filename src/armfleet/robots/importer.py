"""A :class:`Robot` from any URDF serial chain of 7 revolute or continuous joints (``armfleet robots import``)."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from armfleet.errors import ConfigError
from armfleet.robots.robot import Robot
from armfleet.robots.urdf import chain_from_urdf
from armfleet.validate import check_joints

DEFAULT_RADIUS = 0.04


def import_robot(urdf: str | Path, *, base_link: str, tip_link: str, base_xyz=(0.0, 0.0, 0.0),
                 base_rpy=(0.0, 0.0, 0.0), home=None, name: str | None = None,
                 link_radius: float = DEFAULT_RADIUS) -> Robot:
    """The chain ``base_link -> tip_link`` of ``urdf`` as a robot placed at ``base_xyz``/``base_rpy`` in the world.

    Fixed joints are folded in, any joint axis is kept, limits come from the URDF (continuous joints get
    [-pi, pi]). ``home`` defaults to the middle of the joint ranges.
    """
    chain = chain_from_urdf(urdf, base_link=base_link, tip_link=tip_link)
    joints = chain["joints"]
    lower = np.array([j["lower"] for j in joints])
    upper = np.array([j["upper"] for j in joints])
    home = 0.5 * (lower + upper) if home is None else check_joints(np.asarray(home, float), name="--home")
    if home.shape != (7,):
        raise ConfigError(f"--home needs 7 joint values, got {home.shape[0] if home.ndim else 1}")
    if np.any(home < lower) or np.any(home > upper):
        bad = int(np.flatnonzero((home < lower) | (home > upper))[0])
        raise ConfigError(f"--home joint {bad + 1} = {home[bad]:.4g} is outside [{lower[bad]:.4g}, {upper[bad]:.4g}]")
    if name is None:
        try:
            name = ET.parse(urdf).getroot().get("name") or Path(urdf).stem
        except ET.ParseError:
            name = Path(urdf).stem
    return Robot(
        name=name, platform="custom", joint_names=[j["name"] for j in joints],
        origin_xyz=[j["xyz"] for j in joints], origin_rpy=[j["rpy"] for j in joints],
        axes=[j["axis"] for j in joints], tip_xyz=chain["tip"]["xyz"], tip_rpy=chain["tip"]["rpy"],
        lower=lower, upper=upper, velocity=[j["velocity"] for j in joints], home=home,
        base_xyz=base_xyz, base_rpy=base_rpy, base_link=base_link, tip_link=tip_link, link_radius=link_radius,
    )
