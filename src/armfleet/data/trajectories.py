"""Joint-trajectory files written by ``armfleet act`` and read by ``armfleet simulate``.

Every format holds A trajectories of 14 commands (rad) of the robot's 7 joints, each command's time from the
start (s), and per trajectory its goal index among the goals given to ``act``, the goal (m), the predicted end
position (m), the predicted error (m) and whether it was clipped:

* ``.npz``: ``joints`` (A, 14, 7), ``time_from_start`` (14,), ``goal_index`` (A,), ``goals`` (A, 3),
  ``predicted_end_positions`` (A, 3), ``predicted_error_m`` (A,), ``clipped`` (A,), ``refused_index`` (R,).
* ``.csv``: a header ``goal,step,time_from_start,<joint names>`` then one row per command.
* ``.json``: ``{"trajectories": [...]}``, each shaped like ROS ``trajectory_msgs/JointTrajectory``
  (``joint_names``, ``points`` with ``positions`` and ``time_from_start`` ``{sec, nanosec}``, nanosec < 1e9),
  plus the per-trajectory fields above and ``refused`` ({goal, reason}).
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np

from armfleet.errors import ConfigError, FileFormatError
from armfleet.io import atomic_write_bytes, atomic_write_text

FORMATS = (".npz", ".csv", ".json")


def ros_duration(seconds: float) -> dict:
    """``builtin_interfaces/Duration``: whole seconds and nanoseconds in [0, 1e9)."""
    sec, nanosec = divmod(int(round(seconds * 1e9)), 10**9)
    return {"sec": int(sec), "nanosec": int(nanosec)}


def check_format(path: Path) -> None:
    if Path(path).suffix.lower() not in FORMATS:
        raise ConfigError(f"unknown output format {Path(path).suffix!r} of {str(path)!r}: use .npz, .csv or .json")


def write_trajectories(path: Path, joint_names, plan, duration: float, *, overwrite: bool = False) -> int:
    """Write the accepted trajectories of an :class:`~armfleet.policy.act.ActPlan`; returns how many."""
    path = Path(path)
    check_format(path)
    idx = plan.accepted
    commands = plan.commands[idx]
    times = np.linspace(0.0, duration, commands.shape[1] + 1)[1:]
    fields = {"goal_index": idx, "goals": plan.goals[idx], "predicted_end_positions": plan.end[idx],
              "predicted_error_m": plan.error[idx], "clipped": plan.clipped[idx]}
    suffix = path.suffix.lower()
    if suffix == ".npz":
        buf = io.BytesIO()
        np.savez(buf, joints=commands, time_from_start=times,
                 refused_index=np.array([g for g, _ in plan.refused], np.int64), **fields)
        atomic_write_bytes(path, buf.getvalue(), overwrite=overwrite)
    elif suffix == ".csv":
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow(["goal", "step", "time_from_start", *joint_names])
        for g, traj in zip(idx, commands):
            for k, q in enumerate(traj):
                writer.writerow([int(g), k, f"{times[k]:.9f}", *(f"{v:.12g}" for v in q)])
        atomic_write_text(path, buf.getvalue(), overwrite=overwrite)
    else:
        msgs = [{"joint_names": list(joint_names),
                 "points": [{"positions": q.tolist(), "time_from_start": ros_duration(t)} for q, t in zip(traj, times)],
                 **{k: np.asarray(v[a]).tolist() for k, v in fields.items()}}
                for a, traj in enumerate(commands)]
        refused = [{"goal": int(g), "reason": why} for g, why in plan.refused]
        atomic_write_text(path, json.dumps({"trajectories": msgs, "refused": refused}, indent=1) + "\n",
                          overwrite=overwrite)
    return len(idx)


def read_trajectories(path: str | Path, *, with_goals: bool = False):
    """Joint commands (A, T, 7) and the duration (s, or None if the file has none) of any format above; with
    ``with_goals`` also the goals (A, 3) m, or None where the file has none (.csv)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in FORMATS:
        raise FileFormatError(f"unknown trajectory format {suffix!r}: give the .npz, .csv or .json of `armfleet act`")
    goals = None
    try:
        if suffix == ".npz":
            with np.load(path, allow_pickle=False) as npz:
                joints = np.asarray(npz["joints"], np.float64)
                duration = float(npz["time_from_start"][-1]) if "time_from_start" in npz else None
                goals = np.asarray(npz["goals"], np.float64) if "goals" in npz else None
        elif suffix == ".json":
            msgs = json.loads(path.read_text())["trajectories"]
            joints = np.array([[p["positions"] for p in m["points"]] for m in msgs], np.float64)
            last = msgs[0]["points"][-1]["time_from_start"]
            duration = last["sec"] + last["nanosec"] * 1e-9
            goals = np.array([m["goals"] for m in msgs], np.float64) if all("goals" in m for m in msgs) else None
        else:
            with path.open(newline="") as handle:
                rows = list(csv.reader(handle))
            header, body = rows[0], rows[1:]
            if header[:3] != ["goal", "step", "time_from_start"] or len(header) != 10:
                raise ValueError("the header is not goal,step,time_from_start and 7 joint names")
            by_goal: dict[int, list] = {}
            for row in body:
                if len(row) != 10:
                    raise ValueError(f"a row has {len(row)} columns, expected 10")
                by_goal.setdefault(int(row[0]), []).append([float(v) for v in row[3:]])
            joints = np.array([by_goal[g] for g in sorted(by_goal)], np.float64)
            duration = float(body[-1][2]) if body else None
    except (OSError, EOFError, KeyError, ValueError, IndexError, TypeError) as exc:
        raise FileFormatError(f"cannot read trajectories {str(path)!r} ({exc}): give a file `armfleet act` wrote") \
            from exc
    if joints.ndim == 2:
        joints = joints[None]
    if joints.ndim != 3 or joints.shape[0] == 0 or joints.shape[-1] != 7:
        raise FileFormatError(f"trajectories {str(path)!r} have shape {joints.shape}: expected A x T x 7")
    if goals is not None and (goals.shape != (len(joints), 3) or not np.all(np.isfinite(goals))):
        goals = None
    return (joints, duration, goals) if with_goals else (joints, duration)
