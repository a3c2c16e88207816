"""The :class:`Robot`: one 7-DoF arm with its kinematics, limits, home posture and base pose in the world."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from armfleet.errors import ConfigError, FileFormatError
from armfleet.io import atomic_write_text, read_json
from armfleet.robots.kinematics import N_JOINTS, KinParams, chain_frames
from armfleet.robots.transforms import rpy_matrix
from armfleet.validate import check_joints

FORMAT_VERSION = 1
#: how a user makes a robot description from a URDF (named in the errors of a file that is not one)
IMPORT_COMMAND = "`armfleet robots import URDF --base-link L --tip-link L --out robot.json`"


def _arr(value, shape, name) -> np.ndarray:
    try:
        out = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"robot field {name} is not numeric ({exc}): expected shape {shape}") from exc
    if out.shape != shape:
        raise ConfigError(f"robot field {name} has shape {out.shape}, expected {shape}")
    if not np.all(np.isfinite(out)):
        raise ConfigError(f"robot field {name} holds NaN or inf: {out.tolist()}")
    out.setflags(write=False)
    return out


@dataclasses.dataclass(frozen=True, eq=False)
class Robot:
    """A serial 7-joint arm. All angles in radians, lengths in metres, poses in the shared world frame.

    origin_xyz, origin_rpy (7, 3): each joint's origin relative to the previous joint frame (fixed joints
    folded in); axes (7, 3): unit joint axes; tip_xyz, tip_rpy (3,): tool point relative to the last joint frame;
    lower, upper (7,): position limits; velocity (7,): speed limits (rad/s); home (7,): the start posture;
    base_xyz, base_rpy (3,): base pose in the world; link_radius: capsule radius of the collision model;
    link_scale (8,): the factors applied to the nominal joint-origin translations (all 1 for a nominal robot).
    """

    name: str
    platform: str
    joint_names: tuple[str, ...]
    origin_xyz: np.ndarray
    origin_rpy: np.ndarray
    axes: np.ndarray
    tip_xyz: np.ndarray
    tip_rpy: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    home: np.ndarray
    base_xyz: np.ndarray
    base_rpy: np.ndarray
    base_link: str
    tip_link: str
    link_radius: float
    link_scale: np.ndarray = dataclasses.field(default_factory=lambda: np.ones(N_JOINTS + 1))

    def __post_init__(self):
        n = N_JOINTS
        for name, shape in (("origin_xyz", (n, 3)), ("origin_rpy", (n, 3)), ("axes", (n, 3)),
                            ("tip_xyz", (3,)), ("tip_rpy", (3,)), ("lower", (n,)), ("upper", (n,)),
                            ("velocity", (n,)), ("home", (n,)), ("base_xyz", (3,)), ("base_rpy", (3,)),
                            ("link_scale", (n + 1,))):
            object.__setattr__(self, name, _arr(getattr(self, name), shape, name))
        for name in ("name", "platform", "base_link", "tip_link"):
            if not isinstance(getattr(self, name), str):
                raise ConfigError(f"robot field {name} = {getattr(self, name)!r} is not a string")
        if isinstance(self.joint_names, str) or not isinstance(self.joint_names, list | tuple) or not all(
                isinstance(j, str) for j in self.joint_names):
            raise ConfigError(f"robot field joint_names = {self.joint_names!r} is not a list of {n} names")
        object.__setattr__(self, "joint_names", tuple(self.joint_names))
        if len(self.joint_names) != n:
            raise ConfigError(f"robot {self.name!r} has {len(self.joint_names)} joint names, expected {n}")
        norms = np.linalg.norm(self.axes, axis=1)
        if np.any(norms < 1e-9):
            raise ConfigError(f"robot {self.name!r}: joint {int(np.argmin(norms)) + 1} has a zero axis: give a unit "
                              "rotation axis for every joint")
        object.__setattr__(self, "axes", self.axes / norms[:, None])
        if np.any(self.lower >= self.upper):
            raise ConfigError(f"robot {self.name!r}: every lower limit must be below its upper limit")
        if np.any(self.velocity <= 0):
            raise ConfigError(f"robot {self.name!r}: velocity limits must be positive, got {self.velocity}")
        if np.any(self.home < self.lower) or np.any(self.home > self.upper):
            raise ConfigError(f"robot {self.name!r}: home {self.home.tolist()} is outside the joint limits")
        if isinstance(self.link_radius, bool) or not isinstance(self.link_radius, int | float) or not (
                0 < self.link_radius < float("inf")):
            raise ConfigError(f"robot {self.name!r}: link_radius must be positive, got {self.link_radius}")

    # ---------------------------------------------------------------- kinematics
    def kin_params(self, dtype=np.float64) -> KinParams:
        """The chain as a :class:`KinParams` of NumPy arrays (convert with ``jnp.asarray`` for JAX)."""
        origin_rot = np.concatenate([rpy_matrix(self.origin_rpy), rpy_matrix(self.tip_rpy)[None]])
        origin_pos = np.concatenate([self.origin_xyz, self.tip_xyz[None]])
        return KinParams(
            rpy_matrix(self.base_rpy).astype(dtype), self.base_xyz.astype(dtype),
            origin_rot.astype(dtype), origin_pos.astype(dtype), self.axes.astype(dtype),
        )

    def fk(self, q) -> np.ndarray:
        """World-frame tool-point positions (..., 3) in metres for joint values q (..., 7) in radians."""
        q = check_joints(q, name="q")
        return chain_frames(self.kin_params(), q).points[..., -1, :]

    def joint_positions(self, q) -> np.ndarray:
        """World-frame base origin, 7 joint origins and tool point (..., 9, 3) for q (..., 7)."""
        q = check_joints(q, name="q")
        return chain_frames(self.kin_params(), q).points

    # ---------------------------------------------------------------- files
    def to_dict(self) -> dict:
        out = {"format_version": FORMAT_VERSION}
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            out[field.name] = value.tolist() if isinstance(value, np.ndarray) else value
        out["joint_names"] = list(self.joint_names)
        return out

    @classmethod
    def from_dict(cls, data: dict, *, source: str = "robot description") -> Robot:
        if "format_version" not in data:
            raise FileFormatError(f"{source} is not an armfleet robot file (no format_version): write one with "
                                  f"{IMPORT_COMMAND}")
        if data.get("format_version") != FORMAT_VERSION:
            raise FileFormatError(
                f"{source} has format_version {data.get('format_version')!r}, expected {FORMAT_VERSION}: "
                "re-export it with this armfleet version"
            )
        names = {f.name for f in dataclasses.fields(cls)}
        missing = sorted(n for n in names if n not in data and n != "link_scale")
        if missing:
            raise FileFormatError(f"{source} lacks the fields {missing}: it is not an armfleet robot file")
        try:
            return cls(**{k: v for k, v in data.items() if k in names})
        except ConfigError as exc:
            raise FileFormatError(f"{source}: {exc}") from exc

    def save(self, path: str | Path, *, overwrite: bool = False) -> None:
        """Write the robot as JSON (atomically; an existing file only with ``overwrite``)."""
        atomic_write_text(path, json.dumps(self.to_dict(), indent=1) + "\n", overwrite=overwrite)

    @classmethod
    def load(cls, path: str | Path) -> Robot:
        """Read a robot written by :meth:`save`."""
        if Path(path).suffix.lower() in (".urdf", ".xacro") and Path(path).is_file():
            raise FileFormatError(f"robot file {str(path)!r} is a URDF, not a robot description: import it first "
                                  f"with {IMPORT_COMMAND}")
        return cls.from_dict(read_json(path, what="robot file"), source=f"robot file {str(path)!r}")

    def to_urdf(self, path: str | Path, *, overwrite: bool = False) -> None:
        """Write a kinematic URDF of this robot whose root link is the world frame."""
        from armfleet.robots.urdf import robot_urdf

        atomic_write_text(path, robot_urdf(self), overwrite=overwrite)

    def replace(self, **changes) -> Robot:
        return dataclasses.replace(self, **changes)

    def __repr__(self) -> str:
        return f"Robot(name={self.name!r}, platform={self.platform!r})"
