"""Read a serial chain from a URDF file, and write a robot back as a kinematic URDF.

Reading folds every fixed joint into the origin of the next actuated joint (and the fixed joints after the last
one into the tip transform), so a chain is 7 actuated joints, each ``Trans(xyz) @ RPY(rpy) @ Rot(axis, q)``,
then ``Trans(tip_xyz) @ RPY(tip_rpy)``.

Continuous joints have no limits in URDF; armfleet gives them the documented finite range
:data:`CONTINUOUS_LIMIT` (one full turn centred on zero), so that planning and the degrees-for-radians check have
finite bounds and trajectories never wind up.
"""

from __future__ import annotations

import math
import sys
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import TYPE_CHECKING
from xml.sax.saxutils import quoteattr

import numpy as np

from armfleet.errors import ConfigError, FileFormatError
from armfleet.robots.transforms import homogeneous, matrix_rpy

if TYPE_CHECKING:
    from armfleet.robots.robot import Robot

#: Finite position limits (rad) given to continuous joints: [-pi, pi].
CONTINUOUS_LIMIT = math.pi
N_JOINTS = 7


def _floats(text: str | None, n: int, default: str, what: str) -> list[float]:
    try:
        values = [float(v) for v in (text if text is not None else default).split()]
    except ValueError as exc:
        raise FileFormatError(f"malformed {what} {text!r} in URDF: expected {n} numbers") from exc
    if len(values) != n:
        raise FileFormatError(f"malformed {what} {text!r} in URDF: expected {n} numbers")
    return values


def _number(element, attribute: str, joint, path: Path) -> float:
    text = element.get(attribute)
    try:
        value = float(text)
    except (TypeError, ValueError) as exc:
        raise FileFormatError(f"joint {joint.get('name')!r} in {path.name}: limit {attribute}={text!r} is not a "
                              "number: fix the URDF") from exc
    if not math.isfinite(value):
        raise FileFormatError(f"joint {joint.get('name')!r} in {path.name}: limit {attribute}={text!r} is not "
                              "finite: fix the URDF")
    return value


def chain_from_urdf(path: str | Path, *, base_link: str, tip_link: str, n_joints: int = N_JOINTS) -> dict:
    """The kinematic chain from ``base_link`` to ``tip_link`` of a URDF file, as a JSON-ready dict."""
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise FileFormatError(f"cannot read URDF {str(path)!r} ({exc}): pass a readable URDF file") from exc
    links = {link.get("name") for link in root.findall("link")}
    for role, name in (("base", base_link), ("tip", tip_link)):
        if name not in links:
            raise FileFormatError(
                f"{role} link {name!r} is not in {path.name}: choose one of {sorted(links)[:12]}"
            )
    by_child = {}
    for j in root.findall("joint"):
        for tag in ("parent", "child"):
            if j.find(tag) is None or not j.find(tag).get("link"):
                raise FileFormatError(f"joint {j.get('name')!r} in {path.name} has no <{tag} link=...>: fix the URDF")
        by_child[j.find("child").get("link")] = j
    chain, link, seen = [], tip_link, {tip_link}
    while link != base_link:
        if link not in by_child:
            raise FileFormatError(f"no chain of joints from {base_link!r} to {tip_link!r} in {path.name}")
        joint = by_child[link]
        chain.append(joint)
        link = joint.find("parent").get("link")
        if link in seen:
            raise FileFormatError(f"the joints of {path.name} form a loop through link {link!r}: armfleet needs a "
                                  "serial chain (a tree) from the base link to the tip link")
        seen.add(link)
    chain.reverse()

    joints, acc = [], np.eye(4)
    for joint in chain:
        origin = joint.find("origin")
        xyz = _floats(origin.get("xyz") if origin is not None else None, 3, "0 0 0", "origin xyz")
        rpy = _floats(origin.get("rpy") if origin is not None else None, 3, "0 0 0", "origin rpy")
        acc = acc @ homogeneous(xyz, rpy)
        kind = joint.get("type")
        if kind == "fixed":
            continue
        if kind not in ("revolute", "continuous"):
            raise ConfigError(
                f"joint {joint.get('name')!r} is {kind!r}: armfleet models serial arms of revolute or "
                "continuous joints only"
            )
        axis_el = joint.find("axis")
        axis = np.array(_floats(axis_el.get("xyz") if axis_el is not None else None, 3, "1 0 0", "axis"))
        if np.linalg.norm(axis) < 1e-9:
            raise FileFormatError(f"joint {joint.get('name')!r} has a zero axis in {path.name}")
        limit = joint.find("limit")
        if kind == "continuous":
            lower, upper = -CONTINUOUS_LIMIT, CONTINUOUS_LIMIT
        else:
            if limit is None or limit.get("lower") is None or limit.get("upper") is None:
                raise FileFormatError(f"revolute joint {joint.get('name')!r} has no limits in {path.name}")
            lower = _number(limit, "lower", joint, path)
            upper = _number(limit, "upper", joint, path)
        if limit is None or limit.get("velocity") is None:
            raise FileFormatError(f"joint {joint.get('name')!r} has no velocity limit in {path.name}")
        velocity = _number(limit, "velocity", joint, path)
        joints.append({
            "name": joint.get("name"),
            "type": kind,
            "xyz": acc[:3, 3].tolist(),
            "rpy": matrix_rpy(acc[:3, :3]).tolist(),
            "axis": (axis / np.linalg.norm(axis)).tolist(),
            "lower": lower,
            "upper": upper,
            "velocity": velocity,
        })
        acc = np.eye(4)
    if len(joints) != n_joints:
        raise ConfigError(
            f"the chain {base_link!r} -> {tip_link!r} has {len(joints)} actuated joints; armfleet needs "
            f"exactly {n_joints}: pick other base/tip links"
        )
    return {
        "base_link": base_link,
        "tip_link": tip_link,
        "joints": joints,
        "tip": {"xyz": acc[:3, 3].tolist(), "rpy": matrix_rpy(acc[:3, :3]).tolist()},
    }


def find_package_urdf(relative: str) -> Path:
    """A file inside an installed data package (``rtb-data``, ``example-robot-data``): test/dev extra only."""
    for entry in sys.path:
        candidate = Path(entry) / relative
        if candidate.is_file():
            return candidate
    raise FileFormatError(
        f"{relative!r} not found on sys.path: install the test extra (pip install -e '.[test]')"
    )


def _fmt(values) -> str:
    return " ".join(repr(float(v)) for v in values)


def robot_urdf(robot: Robot) -> str:
    """A kinematic URDF of ``robot``: root link ``world``, the base pose as a fixed joint, the 7 joints, the tip."""
    q = quoteattr
    lines = ['<?xml version="1.0"?>', f'<robot name={q(robot.name)}>', '  <link name="world"/>']
    parent = "world"

    def link_and_joint(name, kind, child, xyz, rpy, extra=""):
        nonlocal parent
        lines.append(f'  <link name={q(child)}/>')
        lines.append(f'  <joint name={q(name)} type="{kind}">')
        lines.append(f'    <parent link={q(parent)}/>\n    <child link={q(child)}/>')
        lines.append(f'    <origin xyz="{_fmt(xyz)}" rpy="{_fmt(rpy)}"/>{extra}')
        lines.append("  </joint>")
        parent = child

    link_and_joint("world_to_base", "fixed", f"{robot.name}_base", robot.base_xyz, robot.base_rpy)
    for i, name in enumerate(robot.joint_names):
        extra = (
            f'\n    <axis xyz="{_fmt(robot.axes[i])}"/>'
            f'\n    <limit lower="{float(robot.lower[i])!r}" upper="{float(robot.upper[i])!r}" '
            f'effort="100" velocity="{float(robot.velocity[i])!r}"/>'
        )
        link_and_joint(name, "revolute", f"{robot.name}_link{i + 1}", robot.origin_xyz[i], robot.origin_rpy[i], extra)
    link_and_joint("tip_joint", "fixed", robot.tip_link, robot.tip_xyz, robot.tip_rpy)
    lines.append("</robot>")
    return "\n".join(lines) + "\n"
