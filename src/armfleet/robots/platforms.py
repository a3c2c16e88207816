"""The four nominal platforms, their placement on the shared table, and the fleet of link-length variants.

World frame: the table top is the plane z = 0, x points away from the robots. Every robot stands on the table
(base z = 0, no yaw) with its base placed so that the common workspace, a box centred at
:data:`WORKSPACE_CENTER`, lies in front of and below its shoulder at a comfortable fraction of its reach:
the YuMi (the shortest arm, about 0.56 m from shoulder to flange) about 0.33 m from it, the Panda and the Gen3
about 0.46 m, the Baxter right arm about 0.52 m. So one region is reachable by every platform, and by the
variants whose links are up to 20% shorter, with an elbow-up posture. The home posture of each platform puts the
tool about 0.1 m above that centre; it was computed once by the IK of :mod:`armfleet.robots.ik` (null space
pulled to mid-range) and rounded to 1e-3 rad.
"""

from __future__ import annotations

import json
from importlib import resources

import jax
import numpy as np

from armfleet.errors import ConfigError, UnknownPlatformError
from armfleet.robots.robot import Robot

PLATFORMS: tuple[str, ...] = ("yumi", "gen3", "panda", "baxter")

#: centre of the common workspace in the world frame (m)
WORKSPACE_CENTER = np.array([0.45, 0.0, 0.25])

#: per platform: (base xyz in the world, home posture (rad), capsule radius of the collision model (m))
PLACEMENT: dict[str, tuple[tuple[float, ...], tuple[float, ...], float]] = {
    # workspace centre in the base frame: yumi (0.35, -0.15, 0.25), gen3 and panda (0.45, 0, 0.25),
    # baxter (0.60, -0.35, 0.25); base = centre - that.
    "yumi": ((0.10, 0.15, 0.0), (-0.253, -0.489, -0.374, 0.924, -0.03, 0.603, 0.0), 0.04),
    "gen3": ((0.0, 0.0, 0.0), (-0.007, 0.342, -0.048, 1.799, -0.018, 0.733, 0.0), 0.04),
    "panda": ((0.0, 0.0, 0.0), (0.0, -0.001, 0.0, -2.206, 0.0, 1.586, 0.0), 0.04),
    "baxter": ((-0.15, 0.35, 0.0), (0.244, -1.402, 0.37, 1.87, 0.128, 1.021, 0.0), 0.05),
}

#: platform letters used in the paper's figures (Y1, K2, ...)
PLATFORM_LETTER = {"yumi": "Y", "gen3": "K", "panda": "F", "baxter": "B"}


def _platform_data() -> dict:
    return json.loads(resources.files("armfleet.robots").joinpath("platforms.json").read_text())


def check_platform(name: str) -> str:
    if name not in PLATFORMS:
        raise UnknownPlatformError(f"unknown platform {name!r}: choose one of {', '.join(PLATFORMS)}")
    return name


def load(name: str) -> Robot:
    """The nominal robot of platform ``name`` (one of :data:`PLATFORMS`), placed on the shared table."""
    check_platform(name)
    data = _platform_data()[name]
    joints = data["joints"]
    base_xyz, home, radius = PLACEMENT[name]
    return Robot(
        name=name,
        platform=name,
        joint_names=[j["name"] for j in joints],
        origin_xyz=[j["xyz"] for j in joints],
        origin_rpy=[j["rpy"] for j in joints],
        axes=[j["axis"] for j in joints],
        tip_xyz=data["tip"]["xyz"],
        tip_rpy=data["tip"]["rpy"],
        lower=[j["lower"] for j in joints],
        upper=[j["upper"] for j in joints],
        velocity=[j["velocity"] for j in joints],
        home=home,
        base_xyz=base_xyz,
        base_rpy=(0.0, 0.0, 0.0),
        base_link=data["base_link"],
        tip_link=data["tip_link"],
        link_radius=radius,
    )


def scaled(robot: Robot, factors, *, name: str) -> Robot:
    """A variant of ``robot`` whose 7 joint-origin translations and tip offset are scaled by ``factors`` (8,)."""
    factors = np.asarray(factors, dtype=np.float64)
    if factors.shape != (8,) or np.any(factors <= 0):
        raise ConfigError(f"link scale factors must be 8 positive numbers, got {factors.tolist()}")
    return robot.replace(
        name=name,
        origin_xyz=robot.origin_xyz * factors[:7, None],
        tip_xyz=robot.tip_xyz * factors[7],
        link_scale=robot.link_scale * factors,
    )


def make_fleet(platforms=PLATFORMS, per_platform: int = 100, seed: int = 0, *,
               scale_range: tuple[float, float] = (0.8, 1.2), indices=None) -> list[Robot]:
    """``per_platform`` variants of each platform, each link factor uniform in ``scale_range``.

    Robot ``k`` of platform ``p`` is named ``f"{p}_{k:03d}"``; its factors come from
    ``fold_in(fold_in(PRNGKey(seed), platform index), k)``, so a robot does not depend on which other platforms
    or how many variants are asked for. Variant 0 is a random variant too (not the nominal robot).
    ``indices`` (optional): only the robots at these positions of the fleet (a shard), each the same robot as in
    the whole fleet.
    """
    if isinstance(platforms, str):
        platforms = tuple(p for p in platforms.split(",") if p)
    lo, hi = scale_range
    if not 0 < lo <= hi:
        raise ConfigError(f"scale_range must satisfy 0 < low <= high, got {scale_range}")
    if per_platform < 1:
        raise ConfigError(f"per_platform must be at least 1, got {per_platform}")
    root = jax.random.PRNGKey(seed)
    wanted = range(len(platforms) * per_platform) if indices is None else [int(i) for i in indices]
    fleet, nominals = [], {}
    for i in wanted:
        p, k = platforms[i // per_platform], i % per_platform
        if p not in nominals:
            nominals[p] = load(check_platform(p))
        nominal = nominals[p]
        pkey = jax.random.fold_in(root, PLATFORMS.index(p))
        u = np.asarray(jax.random.uniform(jax.random.fold_in(pkey, k), (8,), minval=lo, maxval=hi))
        fleet.append(scaled(nominal, u.astype(np.float64), name=f"{p}_{k:03d}"))
    return fleet
