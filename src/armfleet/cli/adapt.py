"""``armfleet robots import``, ``adapt``, ``act`` and ``simulate``: a user's own robot from URDF to checked
joint trajectories."""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import warnings
from pathlib import Path
from typing import Literal

import jax
import numpy as np
import tyro

from armfleet.cli.common import err, out
from armfleet.data.demos import load_demos
from armfleet.errors import ConfigError, FileFormatError, UnreachableError
from armfleet.io import atomic_write_bytes, atomic_write_text
from armfleet.planning.collision import collision_model
from armfleet.planning.trajectory import check_commands
from armfleet.robots.ik import IKConfig, solve_ik
from armfleet.robots.importer import import_robot
from armfleet.robots.robot import Robot
from armfleet.validate import check_array

#: a predicted end position this far from its goal is checked for reachability with IK
REACH_CHECK_M = 0.02


def _warnings_to_stderr():
    def show(message, category, filename, lineno, file=None, line=None):
        err.print(f"warning: {message}")

    warnings.showwarning = show


@dataclasses.dataclass(frozen=True)
class ImportRobot:
    """A robot description (JSON) from any URDF serial chain of 7 revolute or continuous joints."""

    urdf: tyro.conf.Positional[Path]
    base_link: str = ""
    tip_link: str = ""
    out: Path = Path("robot.json")
    base_xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    base_rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    home: tuple[float, float, float, float, float, float, float] | None = None
    """home posture (rad); default the middle of the joint ranges"""
    name: str | None = None

    def run(self) -> None:
        if not self.base_link or not self.tip_link:
            raise ConfigError("give the chain with --base-link LINK --tip-link LINK")
        robot = import_robot(self.urdf, base_link=self.base_link, tip_link=self.tip_link, base_xyz=self.base_xyz,
                             base_rpy=self.base_rpy, home=self.home, name=self.name)
        robot.save(self.out)
        out.print(f"{robot.name}: 7 joints {list(robot.joint_names)}, home tool point "
                  f"{np.round(robot.fk(robot.home), 4).tolist()} m -> {self.out}")


@dataclasses.dataclass(frozen=True)
class Adapt:
    """Adapt a trained meta-model to a robot from its demonstrations (.npz, .csv or .json; see
    armfleet.data.demos)."""

    model: Path
    """an `armfleet reproduce` run directory or an `armfleet meta-train` output"""
    robot: Path
    demos: Path
    out: Path
    keep: Literal["best", "all"] = "best"
    """best: the sample with the lowest support loss; all: all 20"""
    seed: int = 0

    def run(self) -> None:
        from armfleet.policy.adapted import adapt_robot, load_model, save_adapted

        _warnings_to_stderr()
        robot = Robot.load(self.robot)
        joints, ends = load_demos(self.demos, robot)
        model = load_model(self.model)
        states, summary = adapt_robot(model, robot, joints, ends, key=jax.random.PRNGKey(self.seed), keep=self.keep)
        save_adapted(self.out, model, robot, states, summary)
        if summary["warning"]:
            err.print(f"warning: {summary['warning']}")
        fit = [d["end_error_m"] * 100 for d in summary["per_demo"]]
        out.print(f"adapted {summary['method']} to {robot.name} from {summary['demonstrations']} demonstrations: "
                  f"demo end errors {np.round(fit, 2).tolist()} cm, end spread across samples "
                  f"{summary['end_spread_m'] * 100:.2f} cm -> {self.out}")


def parse_goals(spec: str) -> np.ndarray:
    """Goals from a file (.npy, .npz with 'goals', .csv x,y,z, .json list) or 'x,y,z[;x,y,z...]'."""
    path = Path(spec)
    try:
        if path.suffix.lower() in (".npy", ".npz", ".csv", ".json") and path.exists():
            if path.suffix.lower() == ".npy":
                goals = np.load(path, allow_pickle=False)
            elif path.suffix.lower() == ".npz":
                with np.load(path, allow_pickle=False) as npz:
                    goals = npz["goals"]
            elif path.suffix.lower() == ".csv":
                goals = np.loadtxt(path, delimiter=",", ndmin=2)
            else:
                goals = np.asarray(json.loads(path.read_text()), dtype=float)
        else:
            goals = np.array([[float(v) for v in part.split(",")] for part in spec.split(";") if part.strip()])
    except (OSError, ValueError, KeyError) as exc:
        raise FileFormatError(f"cannot read goals {spec!r} ({exc}): give 'x,y,z' in metres or a file of them") from exc
    return check_array(np.atleast_2d(goals), name="goals", tail=(3,))


def write_trajectories(path: Path, robot: Robot, commands, duration: float, extra: dict) -> None:
    suffix = path.suffix.lower()
    times = np.linspace(0.0, duration, commands.shape[1] + 1)[1:]
    if suffix == ".npz":
        buf = io.BytesIO()
        np.savez(buf, joints=commands, time_from_start=times, **extra)
        atomic_write_bytes(path, buf.getvalue())
    elif suffix == ".csv":
        buf = io.StringIO()
        writer = csv.writer(buf)
        writer.writerow(["goal", "step", "time_from_start", *robot.joint_names])
        for g, traj in enumerate(commands):
            for k, q in enumerate(traj):
                writer.writerow([g, k, f"{times[k]:.6f}", *(f"{v:.9f}" for v in q)])
        atomic_write_text(path, buf.getvalue())
    elif suffix == ".json":
        msgs = [{"joint_names": list(robot.joint_names),
                 "points": [{"positions": q.tolist(), "time_from_start": {"sec": int(t), "nanosec": int(round(
                     (t - int(t)) * 1e9))}} for q, t in zip(traj, times)]} for traj in commands]
        atomic_write_text(path, json.dumps({"trajectories": msgs, **{k: np.asarray(v).tolist()
                                                                      for k, v in extra.items()}}, indent=1))
    else:
        raise ConfigError(f"unknown output format {suffix!r}: use .npz, .csv or .json")


@dataclasses.dataclass(frozen=True)
class Act:
    """Joint trajectories for goals, checked against the robot's limits and collision model before writing."""

    policy: Path
    goals: str
    """a file (.npy, .npz 'goals', .csv, .json) or 'x,y,z[;x,y,z]' in metres, world frame"""
    out: Path
    duration: float = 5.0
    """seconds from home to the last command"""
    clip: bool = False
    """clip commands beyond the position limits (and mark them) instead of refusing"""

    def run(self) -> None:
        from armfleet.policy.adapted import load_adapted

        if self.duration <= 0:
            raise ConfigError(f"--duration must be positive, got {self.duration}")
        policy = load_adapted(self.policy)
        robot = policy.robot
        goals = parse_goals(self.goals)
        commands = policy.commands(goals)
        clipped = np.zeros(len(goals), bool)
        if self.clip:
            before = commands
            commands = np.clip(commands, robot.lower, robot.upper)
            clipped = np.any(before != commands, axis=(1, 2))
        ends = robot.fk(commands[:, -1])
        errors = np.linalg.norm(ends - goals, axis=-1)
        far = np.flatnonzero(errors > REACH_CHECK_M)
        if far.size:
            _, ik_err = solve_ik([robot], goals[far], key=jax.random.PRNGKey(0), cfg=IKConfig())
            for g, e in zip(far, ik_err[0]):
                if e > IKConfig().tolerance:
                    raise UnreachableError(f"goal {g} {np.round(goals[g], 4).tolist()} is out of reach of "
                                           f"{robot.name} ({e:.3f} m short): choose goals in its workspace")
        model = collision_model(robot)
        refused = [(g, why) for g in range(len(goals))
                   if (why := check_commands(robot, commands[g], model, duration=self.duration)) is not None]
        if refused:
            reasons = "; ".join(f"goal {g}: {why}" for g, why in refused[:5])
            raise ConfigError(f"{len(refused)} of {len(goals)} trajectories refused, nothing written ({reasons})"
                              + ("" if self.clip else "; --clip clips position-limit violations"))
        write_trajectories(self.out, robot, commands, self.duration,
                           {"goals": goals, "predicted_end_positions": ends, "predicted_error_m": errors,
                            "clipped": clipped})
        for g in range(len(goals)):
            mark = " (clipped)" if clipped[g] else ""
            out.print(f"goal {g}: predicted end {np.round(ends[g], 4).tolist()}, error {errors[g] * 100:.2f} cm{mark}")
        err.print(f"wrote {len(goals)} checked trajectories to {self.out}")


def read_trajectories(path: Path) -> tuple[np.ndarray, float | None]:
    suffix = path.suffix.lower()
    try:
        if suffix == ".npz":
            with np.load(path, allow_pickle=False) as npz:
                joints = npz["joints"]
                duration = float(npz["time_from_start"][-1]) if "time_from_start" in npz else None
        elif suffix == ".json":
            data = json.loads(path.read_text())
            msgs = data["trajectories"]
            joints = np.array([[p["positions"] for p in m["points"]] for m in msgs])
            last = msgs[0]["points"][-1]["time_from_start"]
            duration = last["sec"] + last["nanosec"] * 1e-9
        else:
            raise FileFormatError(f"unknown trajectory format {suffix!r}: give the .npz or .json of `armfleet act`")
    except (OSError, KeyError, ValueError, IndexError) as exc:
        raise FileFormatError(f"cannot read trajectories {str(path)!r} ({exc})") from exc
    joints = np.asarray(joints, float)
    if joints.ndim == 2:
        joints = joints[None]
    return joints, duration


@dataclasses.dataclass(frozen=True)
class Simulate:
    """Play trajectories in MuJoCo; report final tool positions and tracking error; optionally render a video."""

    robot: Path
    trajectory: Path
    video: Path | None = None
    """.gif (or .mp4 with ffmpeg); a still frame is written beside it as .png"""
    duration: float | None = None
    """seconds; default the trajectory file's time_from_start, else 5"""

    def run(self) -> None:
        from armfleet.robots.sim import simulate
        from armfleet.validate import check_joints

        robot = Robot.load(self.robot)
        joints, duration = read_trajectories(self.trajectory)
        check_joints(joints, name="trajectory joints")
        duration = self.duration or duration or 5.0
        finals, worst = simulate(robot, joints, duration=duration, video=self.video)
        expected = robot.fk(joints[:, -1])
        for g, (f, e) in enumerate(zip(finals, expected)):
            out.print(f"trajectory {g}: final tool {np.round(f, 4).tolist()} m, {np.linalg.norm(f - e) * 1000:.2f} mm "
                      "from the commanded posture's FK")
        out.print(f"largest joint tracking error after settling: {worst:.2e} rad")
        if self.video:
            err.print(f"wrote {self.video}")
