"""``armfleet generate``: write one reaching-trajectory dataset."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Annotated, Literal

import tyro
from rich.table import Table

from armfleet.cli.common import err, executor_config, out, progress_bar
from armfleet.data import GenerateConfig, TargetConfig
from armfleet.data.dataset import DATASET_KIND
from armfleet.data.generate import summary_rows
from armfleet.data.shards import SHARD_ROBOTS, write_dataset
from armfleet.executors import make_executor
from armfleet.io import claim_directory


@dataclasses.dataclass(frozen=True)
class Generate:
    """Generate the fleet's reaching trajectories (robots, shared targets, 14-step joint trajectories)."""

    out: Path
    """output directory: new, an unfinished dataset of the same options (resumed), or an earlier dataset with
    --overwrite (replaced)"""
    platforms: str = "yumi,gen3,panda,baxter"
    """comma-separated platforms"""
    per_platform: int = 100
    """link-length variants per platform"""
    targets: int = 200
    """goal positions shared by every robot"""
    seed: int = 0
    """seed of the link-length variants and the targets"""
    planner: Literal["auto", "straight", "rrt"] = "auto"
    """auto: straight joint-space motion when valid, RRTConnect otherwise"""
    planar: bool = False
    """targets on a plane at fixed height (the paper's 2-D variant)"""
    overwrite: bool = False
    """replace an earlier dataset at --out"""
    executor: Literal["local", "processes", "ray"] = "local"
    """where the shards are computed: local (this process; its IK and collision checks already use every core),
    processes (--workers worker processes of this machine) or ray (one task per shard; pip install ray); the data
    are the same with each"""
    address: Annotated[str | None, tyro.conf.arg(metavar="ADDR")] = None
    """with --executor ray: an existing Ray cluster (auto or HOST:PORT); default a local cluster of --workers"""
    workers: Annotated[int | None, tyro.conf.arg(metavar="INT")] = None
    """worker processes (--executor processes) or CPUs of the local Ray cluster (--executor ray, no --address);
    default one per core"""
    shard_robots: int = SHARD_ROBOTS
    """robots per shard (one work unit each); the data do not depend on it"""

    def config(self) -> GenerateConfig:
        return GenerateConfig(
            platforms=tuple(p.strip() for p in self.platforms.split(",") if p.strip()),
            per_platform=self.per_platform, seed=self.seed, planner=self.planner,
            targets=TargetConfig(count=self.targets, planar=self.planar),
        )

    def run(self) -> None:
        cfg = self.config()
        ex_cfg = executor_config(self.executor, self.address, self.workers)
        start = time.perf_counter()
        with claim_directory(self.out, DATASET_KIND, overwrite=self.overwrite, resumable=True):
            executor = make_executor(ex_cfg)  # Ray starts before this process runs any JAX computation
            with progress_bar() as update:
                counts = write_dataset(cfg, self.out, executor=executor, shard_robots=self.shard_robots,
                                       overwrite=self.overwrite, progress=update)
        err.print(f"wrote {self.out} in {time.perf_counter() - start:.1f} s")
        print_summary(summary_rows(counts), len(cfg.platforms) * cfg.per_platform, cfg.targets.count)


def print_summary(rows, n_robots: int, n_targets: int) -> None:
    table = Table(title=f"{n_robots} robots x {n_targets} targets")
    for col in ("platform", "robots", "IK success", "straight", "RRT", "valid", "dropped", "drop reasons"):
        table.add_column(col, justify="left" if col in ("platform", "drop reasons") else "right")
    for row in rows:
        reasons = ", ".join(f"{k}: {v}" for k, v in row["drop_reasons"].items()) or "-"
        table.add_row(row["platform"], str(row["robots"]), f"{100 * row['ik_success']:.2f}%", str(row["straight"]),
                      str(row["rrt"]), str(row["valid"]), str(row["dropped"]), reasons)
    out.print(table)
