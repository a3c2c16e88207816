"""The reaching-trajectory dataset on disk: ``arrays.npz`` + ``robots.json`` + ``manifest.json`` in one directory.

Arrays (R robots, N targets): targets (N, 3) float64; trajectories (R, N, 14, 7) float64 joint commands (rad);
end_positions (R, N, 3) float64 tool point at the last command (world frame, m); valid (R, N) bool;
reason (R, N) int8 index into ``manifest["reasons"]``; planner (R, N) int8 (0 straight, 1 RRT, -1 none);
ik_error (R, N) float64 (m). The npz holds plain arrays only and is read with ``allow_pickle=False``.
The directory is written beside its final place and renamed into it, so a reader never sees half a dataset.
"""

from __future__ import annotations

import dataclasses
import json
import zipfile
from pathlib import Path

import numpy as np

from armfleet.errors import FileFormatError
from armfleet.io import atomic_directory, read_json
from armfleet.robots.robot import Robot

FORMAT = "armfleet-dataset"
FORMAT_VERSION = 1
#: the output kind of a dataset directory (armfleet.io)
DATASET_KIND = "dataset"
ARRAYS = ("targets", "trajectories", "end_positions", "valid", "reason", "planner", "ik_error")


@dataclasses.dataclass(frozen=True, eq=False)
class Dataset:
    robots: list[Robot]
    targets: np.ndarray
    trajectories: np.ndarray
    end_positions: np.ndarray
    valid: np.ndarray
    reason: np.ndarray
    planner: np.ndarray
    ik_error: np.ndarray
    manifest: dict

    def robot_index(self, name: str) -> int:
        names = [r.name for r in self.robots]
        if name not in names:
            raise FileFormatError(f"robot {name!r} is not in this dataset: it has {names[:6]}...")
        return names.index(name)

    def save(self, directory: str | Path, *, overwrite: bool = False) -> Path:
        """Write the dataset (atomically; an existing dataset is replaced only with ``overwrite``)."""
        with atomic_directory(directory, kind=DATASET_KIND, overwrite=overwrite) as tmp:
            np.savez(tmp / "arrays.npz", **{k: getattr(self, k) for k in ARRAYS})
            (tmp / "robots.json").write_text(json.dumps([r.to_dict() for r in self.robots]) + "\n")
            (tmp / "manifest.json").write_text(json.dumps(self.manifest, indent=1) + "\n")
        return Path(directory)


def load_dataset(directory: str | Path) -> Dataset:
    """Read a dataset written by ``armfleet generate``; every problem is one :class:`FileFormatError` line."""
    directory = Path(directory)
    if not directory.is_dir():
        raise FileFormatError(f"dataset {str(directory)!r} is not a directory: run `armfleet generate --out DIR`")
    manifest = read_json(directory / "manifest.json", what="dataset manifest")
    if manifest.get("format") != FORMAT or manifest.get("format_version") != FORMAT_VERSION:
        raise FileFormatError(
            f"{str(directory)!r} is format {manifest.get('format')!r} v{manifest.get('format_version')!r}, "
            f"expected {FORMAT!r} v{FORMAT_VERSION}: regenerate it with this armfleet"
        )
    try:
        robots_json = json.loads((directory / "robots.json").read_text())
        with np.load(directory / "arrays.npz", allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in ARRAYS}
    except (OSError, EOFError, ValueError, KeyError, zipfile.BadZipFile) as exc:
        raise FileFormatError(f"dataset {str(directory)!r} is corrupt ({exc}): regenerate it") from exc
    if not isinstance(robots_json, list) or not all(isinstance(d, dict) for d in robots_json):
        raise FileFormatError(f"dataset {str(directory)!r}: robots.json is not a list of robots: regenerate it")
    robots = [Robot.from_dict(d, source=f"robot {i} of {str(directory)!r}") for i, d in enumerate(robots_json)]
    n_r, n_t = len(robots), len(arrays["targets"])
    expected = {"targets": (n_t, 3), "trajectories": (n_r, n_t, 14, 7), "end_positions": (n_r, n_t, 3),
                "valid": (n_r, n_t), "reason": (n_r, n_t), "planner": (n_r, n_t), "ik_error": (n_r, n_t)}

    for name, shape in expected.items():
        if arrays[name].shape != shape:
            raise FileFormatError(
                f"dataset {str(directory)!r}: {name} has shape {arrays[name].shape}, expected {shape}: regenerate it"
            )
    return Dataset(robots=robots, manifest=manifest, **arrays)
