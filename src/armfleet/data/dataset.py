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
#: the arrays with a leading robot axis (a shard of a sharded dataset holds these for its robots)
PER_ROBOT = ARRAYS[1:]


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


def load_dataset(directory: str | Path, robots=None) -> Dataset:
    """Read a dataset written by ``armfleet generate`` (sharded, format 2) or by :meth:`Dataset.save` (one file,
    format 1); every problem is one :class:`FileFormatError` line.

    ``robots`` (optional): the robots to read, as fleet indices or names, in that order; of a sharded dataset only
    the shards that hold them are read.
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise FileFormatError(f"dataset {str(directory)!r} is not a directory: run `armfleet generate --out DIR`")
    if not (directory / "manifest.json").exists() and (directory / "pending.json").exists():
        raise FileFormatError(f"dataset {str(directory)!r} is unfinished: rerun the `armfleet generate` that wrote "
                              "it to complete it")
    manifest = read_json(directory / "manifest.json", what="dataset manifest")
    version = manifest.get("format_version")
    if manifest.get("format") != FORMAT or version not in (FORMAT_VERSION, 2):
        raise FileFormatError(
            f"{str(directory)!r} is format {manifest.get('format')!r} v{manifest.get('format_version')!r}, "
            f"expected {FORMAT!r} v{FORMAT_VERSION} or v2: regenerate it with this armfleet"
        )
    try:
        if version == 2:
            robots_json, arrays = _read_shards(directory, manifest, robots)
        else:
            robots_json = json.loads((directory / "robots.json").read_text())
            with np.load(directory / "arrays.npz", allow_pickle=False) as npz:
                arrays = {k: npz[k] for k in ARRAYS}
    except (OSError, EOFError, ValueError, KeyError, TypeError, zipfile.BadZipFile) as exc:
        if isinstance(exc, FileFormatError):
            raise
        raise FileFormatError(f"dataset {str(directory)!r} is corrupt ({exc}): regenerate it") from exc
    if not isinstance(robots_json, list) or not all(isinstance(d, dict) for d in robots_json):
        raise FileFormatError(f"dataset {str(directory)!r}: robots.json is not a list of robots: regenerate it")
    if version == 1 and robots is not None:
        pick = _robot_positions([d.get("name") for d in robots_json], robots, directory)
        robots_json = [robots_json[i] for i in pick]
        arrays = {k: (v if k == "targets" else v[pick]) for k, v in arrays.items()}
    robot_list = [Robot.from_dict(d, source=f"robot {i} of {str(directory)!r}") for i, d in enumerate(robots_json)]
    n_r, n_t = len(robot_list), len(arrays["targets"])
    expected = {"targets": (n_t, 3), "trajectories": (n_r, n_t, 14, 7), "end_positions": (n_r, n_t, 3),
                "valid": (n_r, n_t), "reason": (n_r, n_t), "planner": (n_r, n_t), "ik_error": (n_r, n_t)}

    for name, shape in expected.items():
        if arrays[name].shape != shape:
            raise FileFormatError(
                f"dataset {str(directory)!r}: {name} has shape {arrays[name].shape}, expected {shape}: regenerate it"
            )
    return Dataset(robots=robot_list, manifest=manifest, **arrays)


def _robot_positions(names: list, wanted, directory: Path) -> list[int]:
    """Fleet positions of ``wanted`` (indices or names)."""
    index = {n: i for i, n in enumerate(names)}
    out = []
    for w in wanted:
        if isinstance(w, str):
            if w not in index:
                raise FileFormatError(f"robot {w!r} is not in dataset {str(directory)!r}: it has {names[:4]}...")
            out.append(index[w])
        elif isinstance(w, (int, np.integer)) and not isinstance(w, bool) and 0 <= int(w) < len(names):
            out.append(int(w))
        else:
            raise FileFormatError(f"robot {w!r} is not a robot index of dataset {str(directory)!r} "
                                  f"(0 to {len(names) - 1}) nor a name")
    return out


def _read_shards(directory: Path, manifest: dict, robots) -> tuple[list, dict]:
    shards = manifest["shards"]
    cfg = manifest["config"]
    per = int(cfg["per_platform"])
    names = [f"{p}_{k:03d}" for p in cfg["platforms"] for k in range(per)]
    wanted = list(range(len(names))) if robots is None else _robot_positions(names, robots, directory)
    targets = np.load(directory / "targets.npy", allow_pickle=False)
    robots_json, parts = [], {k: [] for k in PER_ROBOT}
    cache: dict[str, tuple] = {}
    for pos in wanted:
        shard = next((s for s in shards if s["robots"][0] <= pos < s["robots"][1]), None)
        if shard is None:
            raise FileFormatError(f"dataset {str(directory)!r}: no shard holds robot {pos}: regenerate it")
        if shard["name"] not in cache:
            cache.clear()  # one shard in memory at a time (robots are usually asked for in order)
            with np.load(directory / "shards" / f"{shard['name']}.npz", allow_pickle=False) as npz:
                cache[shard["name"]] = (json.loads((directory / "shards" / f"{shard['name']}.json").read_text()),
                                        {k: npz[k] for k in PER_ROBOT})
        shard_robots, shard_arrays = cache[shard["name"]]
        j = pos - shard["robots"][0]
        robots_json.append(shard_robots[j])
        for k in PER_ROBOT:
            parts[k].append(shard_arrays[k][j])
    arrays = {k: (np.stack(v) if v else np.zeros((0,) + (), dtype=np.float64)) for k, v in parts.items()}
    arrays["targets"] = targets
    return robots_json, arrays
