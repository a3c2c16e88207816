"""Demonstrations of a user's robot: K joint trajectories read from .npz, .csv or .json, checked and resampled.

* ``.npz``: ``joints`` (K, T, 7) in radians; optional ``end_positions`` (K, 3) in metres (world frame).
* ``.csv``: a header ``demo,step,q1,...,q7`` then one row per command (demo and step are integers; rows of a
  demo in step order). End positions are computed by FK.
* ``.json``: ``{"joints": [[[q1..q7], ...], ...], "end_positions": [[x, y, z], ...]}`` (end_positions optional).

Trajectories of another length T are resampled to 14 commands (linear interpolation in normalised time) with a
warning. Each demonstration must start near the robot's home (its first command within ``START_TOLERANCE`` rad
of home in every joint): the meta-model only knows motions from home.

Measured end positions are the truth: a robot's description can be wrong (a longer gripper, a link a few percent
off), and demonstrations recorded on the real robot are what adaptation is for. They may differ from the
description's FK of the last command by up to ``MAX_DISCREPANCY``; a larger gap cannot be a gripper or link change
(it is a wrong base pose, another joint order, or another robot) and is refused.
"""

from __future__ import annotations

import csv
import json
import warnings
import zipfile
from pathlib import Path

import numpy as np

from armfleet.errors import ConfigError, FileFormatError, ShapeError
from armfleet.validate import check_array, check_joints

STEPS = 14
MAX_DEMOS = 100
START_TOLERANCE = 0.5
#: measured end positions this far (m) from the description's FK are refused: no gripper or link change explains them
MAX_DISCREPANCY = 0.10


def _read(path: Path):
    suffix = path.suffix.lower()
    if not path.exists():
        raise FileFormatError(f"demonstrations file {str(path)!r} does not exist: check the path")
    try:
        if suffix == ".npz":
            with np.load(path, allow_pickle=False) as npz:
                if "joints" not in npz:
                    raise FileFormatError(f"{path.name} has no 'joints' array (K x T x 7): see `armfleet adapt --help`")
                return npz["joints"], (npz["end_positions"] if "end_positions" in npz else None)
        if suffix == ".json":
            data = json.loads(path.read_text())
            if not isinstance(data, dict) or "joints" not in data:
                raise FileFormatError(f"{path.name} is not an object with 'joints' (K x T x 7): see `armfleet adapt "
                                      "--help`")
            return data["joints"], data.get("end_positions")
        if suffix == ".csv":
            with path.open(newline="") as handle:
                reader = csv.DictReader(handle)
                rows = list(reader)
                header = reader.fieldnames or []
            names = [f"q{i}" for i in range(1, 8)]
            if not rows or any(c not in header for c in ["demo", "step", *names]):
                raise FileFormatError(f"{path.name} needs the columns demo,step,q1..q7 and at least one row")
            demos: dict[int, list] = {}
            for line, row in enumerate(rows, start=2):
                if None in row or any(v is None or v == "" for v in row.values()):
                    raise FileFormatError(f"{path.name} line {line} has {'more' if None in row else 'fewer'} "
                                          f"values than the header's {len(header)} columns: fix the row")
                demos.setdefault(int(row["demo"]), []).append([float(row[n]) for n in names])
            lengths = {len(v) for v in demos.values()}
            if len(lengths) != 1:
                raise ShapeError(f"{path.name}: demonstrations have different lengths {sorted(lengths)}")
            return np.asarray([demos[k] for k in sorted(demos)]), None
    except (KeyError, ValueError, EOFError, zipfile.BadZipFile, OSError) as exc:
        if isinstance(exc, ShapeError | FileFormatError):
            raise
        raise FileFormatError(f"cannot read demonstrations {str(path)!r} ({exc}): see the formats in "
                              "`armfleet adapt --help`") from exc
    raise FileFormatError(f"demonstrations {path.name}: unknown format {suffix!r}; use .npz, .csv or .json")


def resample(joints: np.ndarray, steps: int = STEPS) -> np.ndarray:
    """(K, T, 7) -> (K, steps, 7) by linear interpolation over normalised time (1/T .. 1 -> 1/steps .. 1)."""
    t_in = np.arange(1, joints.shape[1] + 1) / joints.shape[1]
    t_out = np.arange(1, steps + 1) / steps
    return np.stack([[np.interp(t_out, t_in, d[:, j]) for j in range(7)] for d in joints]).transpose(0, 2, 1)


def load_demos(path: str | Path, robot) -> tuple[np.ndarray, np.ndarray]:
    """Checked demonstrations of ``robot``: joints (K, 14, 7) and end positions (K, 3): the measured ones where
    the file has them, else the description's FK."""
    path = Path(path)
    joints, ends = _read(path)
    joints = check_array(joints, name="demonstration joints", tail=())
    if joints.ndim != 3 or joints.shape[-1] != 7:
        raise ShapeError(f"demonstration joints have shape {joints.shape}: expected K x T x 7 (7 joints per command)")
    joints = check_joints(joints, name="demonstration joints")
    k = joints.shape[0]
    if not 1 <= k <= MAX_DEMOS:
        raise ConfigError(f"{k} demonstrations given: armfleet adapts from 1 to {MAX_DEMOS}")
    if joints.shape[1] < 2:
        raise ShapeError(f"demonstrations have {joints.shape[1]} command(s): need at least 2 per trajectory")
    if joints.shape[1] != STEPS:
        warnings.warn(f"demonstrations have {joints.shape[1]} commands: resampled to {STEPS}", stacklevel=2)
        joints = resample(joints)
    start_gap = np.abs(joints[:, 0] - robot.home).max(axis=1)
    if np.any(start_gap > START_TOLERANCE):
        bad = int(np.argmax(start_gap))
        raise ConfigError(
            f"demonstration {bad} starts {start_gap[bad]:.2f} rad from the robot's home: record demonstrations "
            f"from home {np.round(robot.home, 3).tolist()} (or import the robot with --home)")
    computed = robot.fk(joints[:, -1])
    if ends is not None:
        ends = check_array(ends, name="end_positions", tail=(3,))
        if ends.shape != (k, 3):
            raise ShapeError(f"end_positions has shape {ends.shape}, expected ({k}, 3)")
        gap = np.linalg.norm(ends - computed, axis=-1)
        if np.any(gap > MAX_DISCREPANCY):
            bad = int(np.argmax(gap))
            raise ConfigError(
                f"end_positions[{bad}] is {gap[bad] * 100:.1f} cm from the FK of its last command, more than a gripper "
                f"or link change explains ({MAX_DISCREPANCY * 100:.0f} cm): check the robot's base pose (--base-xyz, "
                "--base-rpy at import), its joint order and that the demonstrations are of this robot")
        return joints, ends
    return joints, computed
