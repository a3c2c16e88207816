"""A dataset written as shards by parallel work units, and read back whole or robot by robot.

Layout of a sharded dataset directory (format version 2)::

    manifest.json            as for a one-file dataset, plus "shards": [{"name", "robots": [start, stop]}]
    targets.npy              (N, 3) float64, the targets every robot shares
    shards/NAME.npz          the per-robot arrays of robots [start, stop) (see armfleet.data.dataset)
    shards/NAME.json         those robots

A shard is the output of one work unit: :func:`plan_shard`, a pure function of the config and its robot range
(robots, targets and IK restarts all come from per-robot keys), so the dataset is the same bit for bit whichever
executor runs the units and however many workers there are. Shards are written atomically; while the directory
is unfinished (its marker says ``complete: false``) a rerun with the same config computes only the missing shards.
"""

from __future__ import annotations

import io
import json
from collections.abc import Callable
from pathlib import Path

import jax
import numpy as np

import armfleet
from armfleet.data.dataset import DATASET_KIND, FORMAT, PER_ROBOT
from armfleet.data.generate import GenerateConfig, count_outcomes, merge_counts, plan_robots, to_jsonable
from armfleet.data.targets import sample_targets
from armfleet.errors import ConfigError, OutputError
from armfleet.executors import Executor, LocalExecutor
from armfleet.io import MARKER, atomic_write_bytes, atomic_write_text, is_resumable, marker_text, read_json
from armfleet.io import start_resumable
from armfleet.planning.collision import REASONS
from armfleet.robots.platforms import make_fleet

SHARDED_VERSION = 2
#: robots per shard unless told otherwise: a multiple of the planner's chunk of 16, about 25 MB of float64
SHARD_ROBOTS = 64
_PENDING = "pending.json"


def shared_targets(cfg: GenerateConfig) -> np.ndarray:
    """The targets (N, 3) of the dataset of ``cfg`` (the same draw as :func:`armfleet.data.generate`)."""
    return sample_targets(cfg.targets, key=jax.random.fold_in(jax.random.PRNGKey(cfg.seed), 1))


def shard_ranges(n_robots: int, shard_robots: int) -> list[tuple[int, int]]:
    return [(s, min(s + shard_robots, n_robots)) for s in range(0, n_robots, shard_robots)]


def shard_name(start: int) -> str:
    return f"robots-{start:07d}"


def plan_shard(cfg: GenerateConfig, start: int, stop: int, directory: str) -> dict:
    """Work unit: plan robots [start, stop) of the fleet of ``cfg`` and write their shard into ``directory``.
    Returns the shard's outcome counts (small), never its arrays."""
    robots = make_fleet(cfg.platforms, cfg.per_platform, cfg.seed, scale_range=cfg.scale_range,
                        indices=range(start, stop))
    arrays = plan_robots(robots, shared_targets(cfg), cfg)
    shards = Path(directory) / "shards"
    buf = io.BytesIO()
    np.savez(buf, **{k: arrays[k] for k in PER_ROBOT})
    name = shard_name(start)
    atomic_write_text(shards / f"{name}.json", json.dumps([r.to_dict() for r in robots]) + "\n", overwrite=True)
    atomic_write_bytes(shards / f"{name}.npz", buf.getvalue(), overwrite=True)  # last: its presence means done
    return count_outcomes([r.platform for r in robots], arrays["valid"], arrays["reason"], arrays["planner"],
                          arrays["ik_error"], tolerance=cfg.ik.tolerance)


def _count_shard(directory: Path, name: str, tolerance: float) -> dict:
    robots = json.loads((directory / "shards" / f"{name}.json").read_text())
    with np.load(directory / "shards" / f"{name}.npz", allow_pickle=False) as npz:
        return count_outcomes([r["platform"] for r in robots], npz["valid"], npz["reason"], npz["planner"],
                              npz["ik_error"], tolerance=tolerance)


def write_dataset(cfg: GenerateConfig, directory: str | Path, *, executor: Executor | None = None,
                  shard_robots: int = SHARD_ROBOTS, overwrite: bool = False,
                  progress: Callable[[str, int, int], None] | None = None) -> dict:
    """Generate the dataset of ``cfg`` into ``directory`` as shards, one work unit per shard on ``executor``
    (default: this process). A new directory, an unfinished one of the same config (resumed), or with
    ``overwrite`` an earlier dataset (replaced); anything else is refused (armfleet.io). Returns the outcome
    counts per platform (see :func:`armfleet.data.generate.summary_rows`)."""
    if isinstance(shard_robots, bool) or not isinstance(shard_robots, int) or shard_robots < 1:
        raise ConfigError(f"--shard-robots {shard_robots} must be at least 1")
    executor = executor or LocalExecutor()
    directory = Path(directory)
    pending = {"config": to_jsonable(cfg), "shard_robots": shard_robots}
    if is_resumable(directory, DATASET_KIND) and not overwrite:
        stored = read_json(directory / _PENDING, what="unfinished dataset") if (directory / _PENDING).exists() else {}
        if stored != pending:
            raise OutputError(f"--out {str(directory)!r} holds an unfinished dataset of another config: pass "
                              "--overwrite to start afresh there, or choose a new --out")
    else:
        start_resumable(directory, DATASET_KIND, overwrite=overwrite)
        atomic_write_text(directory / _PENDING, json.dumps(pending, indent=1) + "\n", overwrite=True)
    n_robots = len(cfg.platforms) * cfg.per_platform
    ranges = shard_ranges(n_robots, shard_robots)
    targets = shared_targets(cfg)
    buf = io.BytesIO()
    np.save(buf, targets)
    atomic_write_bytes(directory / "targets.npy", buf.getvalue(), overwrite=True)
    done = [r for r in ranges if (directory / "shards" / f"{shard_name(r[0])}.npz").is_file()]
    todo = [r for r in ranges if r not in done]
    counts, finished = {}, sum(b - a for a, b in done)
    for a, _ in done:  # finished by an earlier, interrupted run: counted from disk
        counts = merge_counts(counts, _count_shard(directory, shard_name(a), cfg.ik.tolerance))
    if progress:
        progress("robots", finished, n_robots)
    for i, shard_counts in executor.map(plan_shard, [(cfg, a, b, str(directory)) for a, b in todo],
                                        describe=lambda i: f"robots {todo[i][0]}-{todo[i][1] - 1} (shard)"):
        counts = merge_counts(counts, shard_counts)
        finished += todo[i][1] - todo[i][0]
        if progress:
            progress("robots", finished, n_robots)
    manifest = {
        "format": FORMAT, "format_version": SHARDED_VERSION, "armfleet_version": armfleet.__version__,
        "seed": cfg.seed, "config": to_jsonable(cfg), "reasons": list(REASONS),
        "planners": {"-1": "none", "0": "straight", "1": "rrt"}, "robots_total": n_robots,
        "targets_total": int(len(targets)),
        "shards": [{"name": shard_name(a), "robots": [a, b]} for a, b in ranges],
    }
    atomic_write_text(directory / "manifest.json", json.dumps(manifest, indent=1) + "\n", overwrite=True)
    (directory / _PENDING).unlink(missing_ok=True)
    atomic_write_text(directory / MARKER, marker_text(DATASET_KIND, complete=True), overwrite=True)
    return counts
