"""``armfleet robots import``, ``adapt``, ``act`` and ``simulate``: a user's own robot from URDF to checked
joint trajectories."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import warnings
from pathlib import Path
from typing import Annotated, Literal

import jax
import numpy as np
import tyro

from armfleet.cli.common import err, out, progress_bar
from armfleet.data.demos import load_demos
from armfleet.data.trajectories import check_format, read_trajectories, write_trajectories
from armfleet.errors import ConfigError, FileFormatError
from armfleet.io import check_file, claim_directory, claim_file
from armfleet.robots.importer import import_robot
from armfleet.robots.robot import Robot
from armfleet.validate import check_array


def _warnings_to_stderr():
    def show(message, category, filename, lineno, file=None, line=None):
        err.print(f"warning: {message}")

    warnings.showwarning = show


@dataclasses.dataclass(frozen=True)
class ImportRobot:
    """A robot description (JSON) from any URDF serial chain of 7 revolute or continuous joints."""

    urdf: tyro.conf.Positional[Path]
    """the URDF file"""
    base_link: str
    """the link the chain starts at (the robot's base, e.g. panda_link0)"""
    tip_link: str
    """the link whose origin is the tool point (e.g. a tool or flange link)"""
    out: Path = Path("robot.json")
    """the robot description to write (JSON)"""
    overwrite: bool = False
    """replace an existing --out file"""
    base_xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """the base link's position in the world (m)"""
    base_rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """the base link's orientation in the world (roll, pitch, yaw, rad)"""
    home: Annotated[tuple[float, float, float, float, float, float, float] | None,
                    tyro.conf.arg(metavar="Q1 Q2 Q3 Q4 Q5 Q6 Q7")] = None
    """home posture (rad); default the middle of the joint ranges"""
    name: Annotated[str | None, tyro.conf.arg(metavar="NAME")] = None
    """the robot's name; default the URDF's"""

    def run(self) -> None:
        check_file(self.out, overwrite=self.overwrite)
        robot = import_robot(self.urdf, base_link=self.base_link, tip_link=self.tip_link, base_xyz=self.base_xyz,
                             base_rpy=self.base_rpy, home=self.home, name=self.name)
        with claim_file(self.out, overwrite=self.overwrite):
            robot.save(self.out, overwrite=self.overwrite)
        out.print(f"{robot.name}: 7 joints {list(robot.joint_names)}, home tool point "
                  f"{np.round(robot.fk(robot.home), 4).tolist()} m -> {self.out}")


@dataclasses.dataclass(frozen=True)
class Adapt:
    """Adapt a trained meta-model to a robot from its demonstrations (.npz, .csv or .json; see
    armfleet.data.demos)."""

    model: Path
    """a shipped model's name (`armfleet models`, e.g. paper-b-blr), an `armfleet meta-train` output, or an
    `armfleet reproduce` run directory (its scenario (b) model of ours)"""
    robot: Path
    """the robot description (`armfleet robots import`)"""
    demos: Path
    """the demonstrations (.npz, .csv or .json), recorded from the robot's home"""
    out: Path
    """the adapted policy directory to write (new, or an earlier `adapt` output with --overwrite)"""
    keep: Literal["best", "all"] = "best"
    """best: the sample with the lowest support loss; all: all 20"""
    seed: int = 0
    """seed of the sampled task latents"""
    overwrite: bool = False
    """replace an earlier `adapt` output at --out"""

    def run(self) -> None:
        from armfleet.policy.adapted import ADAPTED_KIND, adapt_robot, load_model, save_adapted

        _warnings_to_stderr()
        robot = Robot.load(self.robot)
        joints, ends = load_demos(self.demos, robot)
        with claim_directory(self.out, ADAPTED_KIND, overwrite=self.overwrite):
            model = load_model(self.model)
            states, summary, robot = adapt_robot(model, robot, joints, ends, key=jax.random.PRNGKey(self.seed),
                                                 keep=self.keep)
            save_adapted(self.out, model, robot, states, summary, overwrite=self.overwrite)
        for warning in summary["warnings"]:
            err.print(f"warning: {warning}", markup=False)
        fit = [d["end_error_m"] * 100 for d in summary["per_demo"]]
        out.print(f"adapted {summary['method']} to {robot.name} from {summary['demonstrations']} demonstrations: "
                  f"demo end errors {np.round(fit, 2).tolist()} cm; the {summary['samples']} sampled policies' end "
                  f"positions spread by {summary['end_spread_m'] * 100:.2f} cm (the model's own uncertainty)"
                  + (f"; each demonstration's end predicted from the others alone: missed by "
                     f"{summary['cv_end_error_m'] * 100:.2f} cm on average (cross-validated: the reach error to "
                     "expect at new goals)" if "cv_end_error_m" in summary else "")
                  + f" -> {self.out}", markup=False)


def parse_goals(spec: str) -> np.ndarray:
    """Goals (G, 3) in metres from a file (.npy, .npz with 'goals', .csv x,y,z, .json list) or 'x,y,z[;x,y,z...]'."""
    path = Path(spec)
    try:
        if path.suffix.lower() in (".npy", ".npz", ".csv", ".json"):
            if not path.exists():
                raise FileFormatError(f"goals file {spec!r} does not exist: check the path")
            if path.suffix.lower() == ".npy":
                goals = np.load(path, allow_pickle=False)
            elif path.suffix.lower() == ".npz":
                with np.load(path, allow_pickle=False) as npz:
                    goals = npz["goals"]
            elif path.suffix.lower() == ".csv":
                goals = np.loadtxt(path, delimiter=",", ndmin=2)
            else:
                goals = json.loads(path.read_text())
                if not isinstance(goals, list):
                    raise ValueError(f"the JSON holds a {type(goals).__name__}, expected a list of [x, y, z]")
        else:
            goals = [[float(v) for v in part.split(",")] for part in spec.split(";") if part.strip()]
    except (OSError, EOFError, ValueError, KeyError, TypeError) as exc:
        if isinstance(exc, FileFormatError):
            raise
        raise FileFormatError(f"cannot read goals {spec!r} ({exc}): give 'x,y,z' in metres or a file of them") from exc
    goals = check_array(goals, name="goals", tail=(3,))
    if goals.ndim == 1:
        goals = goals[None]
    if goals.ndim != 2 or len(goals) == 0:
        raise ConfigError(f"goals {spec!r} hold no goal: give one or more 'x,y,z' in metres")
    return goals


@dataclasses.dataclass(frozen=True)
class Act:
    """Joint trajectories for goals, each checked against the robot's limits, speeds, collision model and the
    accuracy threshold before anything is written (see armfleet.policy.act)."""

    policy: Path
    """an adapted policy directory (`armfleet adapt`)"""
    goals: str
    """a file (.npy, .npz 'goals', .csv, .json) or 'x,y,z[;x,y,z]' in metres, world frame"""
    out: Path
    """the trajectory file to write: .npz, .csv or .json (ROS JointTrajectory messages)"""
    duration: float = 5.0
    """seconds from home to the last command, in (0, 3600]"""
    clip: bool = False
    """clip commands beyond the position limits (and mark them) instead of refusing"""
    refine: bool = True
    """bend each trajectory smoothly so that its end reaches the goal on the robot model (the description, with its
    tool point calibrated from the demonstrations); --no-refine writes the decoder's commands as they are"""
    max_error_cm: float = 3.0
    """refuse a trajectory whose predicted end position misses its goal by more than this (cm)"""
    partial: bool = False
    """when some goals are refused, write the accepted ones (with their goal indices) instead of nothing"""
    overwrite: bool = False
    """replace an existing --out file"""

    def run(self) -> None:
        from armfleet.policy.act import ActConfig, format_point, plan_actions
        from armfleet.policy.adapted import load_adapted

        cfg = ActConfig(duration=self.duration, clip=self.clip, max_error=self.max_error_cm / 100,
                        refine=self.refine)
        check_format(self.out)
        check_file(self.out, overwrite=self.overwrite)
        policy = load_adapted(self.policy)
        goals = parse_goals(self.goals)
        with claim_file(self.out, overwrite=self.overwrite):
            plan = plan_actions(policy, goals, cfg)
            for g, why in plan.refused:
                err.print(f"refused goal {g} {format_point(goals[g])}: {why}", markup=False)
            accepted = plan.accepted
            if len(accepted) == 0 or (plan.refused and not self.partial):
                raise ConfigError(
                    f"{len(plan.refused)} of {len(goals)} goals refused (listed above), nothing written"
                    + (f": pass --partial to write the {len(accepted)} accepted trajectories" if len(accepted) else "")
                )
            n = write_trajectories(self.out, policy.robot.joint_names, plan, cfg.duration, overwrite=self.overwrite)
        for g in accepted:
            mark = " (clipped)" if plan.clipped[g] else ""
            out.print(f"goal {g}: predicted end {format_point(plan.end[g])}, error {plan.error[g] * 100:.2f} cm{mark}",
                      markup=False)
        refused = f", {len(plan.refused)} goals refused" if plan.refused else ""
        err.print(f"wrote {n} checked {'trajectory' if n == 1 else 'trajectories'} to {self.out}{refused}")


@dataclasses.dataclass(frozen=True)
class Simulate:
    """Play trajectories in MuJoCo; report final tool positions and tracking error; optionally render a video. With
    --pick, replay a pick of the picking experiment instead (--robot and --trajectory left out)."""

    robot: Annotated[Path | None, tyro.conf.arg(metavar="FILE")] = None
    """the robot description (`armfleet robots import`); required unless --pick"""
    trajectory: Annotated[Path | None, tyro.conf.arg(metavar="FILE")] = None
    """a trajectory file of `armfleet act` (.npz, .csv or .json); required unless --pick"""
    pick: Annotated[Path | None, tyro.conf.arg(metavar="FILE")] = None
    """a pick.json of `armfleet reproduce --experiment picking`: replays that pick in its scene (physics, gripper,
    lift) and reports whether the target was lifted; with --video, renders it"""
    video: Annotated[Path | None, tyro.conf.arg(metavar="FILE")] = None
    """.gif (or .mp4 with ffmpeg); a still frame is written beside it as .png"""
    duration: Annotated[float | None, tyro.conf.arg(metavar="SECONDS")] = None
    """seconds; default the trajectory file's time_from_start, else 5"""
    overwrite: bool = False
    """replace existing --video and still files"""

    def run(self) -> None:
        from armfleet.policy.act import MAX_DURATION
        from armfleet.robots.sim import VIDEO_TRAJECTORIES, simulate
        from armfleet.validate import check_joints

        if self.video is not None:
            if self.video.suffix.lower() not in (".gif", ".mp4"):
                raise ConfigError(f"unknown video format {self.video.suffix!r}: use .gif or .mp4")
            check_file(self.video, overwrite=self.overwrite)
            check_file(self.video.with_suffix(".png"), overwrite=self.overwrite)
        if self.pick is not None:
            if self.robot is not None or self.trajectory is not None:
                raise ConfigError("--pick replays a pick file on its own: leave out --robot and --trajectory")
            return self.run_pick()
        if self.robot is None or self.trajectory is None:
            raise ConfigError("simulate needs --robot FILE and --trajectory FILE (or --pick FILE): armfleet simulate "
                              "--robot robot.json --trajectory trajectory.npz")
        robot = Robot.load(self.robot)
        joints, duration, goals = read_trajectories(self.trajectory, with_goals=True)
        check_joints(joints, name="trajectory joints")
        duration = self.duration if self.duration is not None else (duration or 5.0)
        if not (np.isfinite(duration) and 0 < duration <= MAX_DURATION):
            raise ConfigError(f"--duration {duration} is not a time in (0, {MAX_DURATION:g}] seconds")
        with progress_bar() as update:
            def tick(done, total):
                update("simulate", done, total, "MuJoCo playback")

            if self.video is not None:
                with claim_file(self.video, overwrite=self.overwrite):
                    finals, worst = simulate(robot, joints, duration=duration, video=self.video, goals=goals,
                                             overwrite=self.overwrite, progress=tick)
            else:
                finals, worst = simulate(robot, joints, duration=duration, goals=goals, progress=tick)
        expected = robot.fk(joints[:, -1])
        for g, (f, e) in enumerate(zip(finals, expected)):
            out.print(f"trajectory {g}: final tool {np.round(f, 4).tolist()} m, {np.linalg.norm(f - e) * 1000:.2f} mm "
                      "from the commanded posture's FK")
        out.print(f"largest joint tracking error after settling: {worst:.2e} rad")
        if self.video:
            err.print(f"wrote {self.video} (the first {min(len(joints), VIDEO_TRAJECTORIES)} trajectories) and the "
                      f"still {self.video.with_suffix('.png')} (the first one's reached pose, goals in green)")

    def run_pick(self) -> None:
        from armfleet.picking.replay import replay_pick

        with contextlib.ExitStack() as stack:
            if self.video is not None:
                stack.enter_context(claim_file(self.video, overwrite=self.overwrite))
            result = replay_pick(self.pick, video=self.video, overwrite=self.overwrite)
        verdict = "picked" if result.success else "missed"
        out.print(f"{verdict}: target lifted {result.lifted * 100:.1f} cm, held {result.held}, collision stop "
                  f"{result.collision}, tool {result.grasp_error * 100:.2f} cm from the grasp point")
        if self.video:
            err.print(f"wrote {self.video} and the still {self.video.with_suffix('.png')}")


@dataclasses.dataclass(frozen=True)
class Models:
    """The meta-models that ship with armfleet: `armfleet adapt --model NAME` uses one with no training."""

    def run(self) -> None:
        from armfleet.pretrained import available

        models = available()
        if not models:
            out.print("no model ships with this installation")
        for m in models:
            err_cm = m.get("novel_robot_error_cm", {}).get("mean")
            size = sum(p.stat().st_size for p in m["path"].rglob("*") if p.is_file()) / 1e6
            out.print(f"{m['name']}: method {m['method']}, trained on {len(m.get('train_robots', []))} robots "
                      f"({m.get('made_by', '?')}, commit {m.get('commit', '?')}), mean reaching error on its run's "
                      f"novel robots {err_cm:.2f} cm, {size:.1f} MB, {m['path']}" if err_cm is not None else
                      f"{m['name']}: method {m['method']}, {size:.1f} MB, {m['path']}", markup=False)
