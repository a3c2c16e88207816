"""``armfleet generate``: write one reaching-trajectory dataset."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Literal

from rich.table import Table

from armfleet.cli.common import err, out, progress_bar
from armfleet.data import GenerateConfig, TargetConfig, generate, summarize
from armfleet.data.dataset import DATASET_KIND
from armfleet.io import claim_directory


@dataclasses.dataclass(frozen=True)
class Generate:
    """Generate the fleet's reaching trajectories (robots, shared targets, 14-step joint trajectories)."""

    out: Path
    """output directory: new, or an earlier dataset with --overwrite (replaced atomically)"""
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

    def config(self) -> GenerateConfig:
        return GenerateConfig(
            platforms=tuple(p.strip() for p in self.platforms.split(",") if p.strip()),
            per_platform=self.per_platform, seed=self.seed, planner=self.planner,
            targets=TargetConfig(count=self.targets, planar=self.planar),
        )

    def run(self) -> None:
        cfg = self.config()
        start = time.perf_counter()
        with claim_directory(self.out, DATASET_KIND, overwrite=self.overwrite):
            with progress_bar() as update:
                ds = generate(cfg, progress=update)
            ds.save(self.out, overwrite=self.overwrite)
        err.print(f"wrote {self.out} in {time.perf_counter() - start:.1f} s")
        print_summary(ds)


def print_summary(ds) -> None:
    table = Table(title=f"{len(ds.robots)} robots x {len(ds.targets)} targets")
    for col in ("platform", "robots", "IK success", "straight", "RRT", "valid", "dropped", "drop reasons"):
        table.add_column(col, justify="left" if col in ("platform", "drop reasons") else "right")
    for row in summarize(ds):
        reasons = ", ".join(f"{k}: {v}" for k, v in row["drop_reasons"].items()) or "-"
        table.add_row(row["platform"], str(row["robots"]), f"{100 * row['ik_success']:.2f}%", str(row["straight"]),
                      str(row["rrt"]), str(row["valid"]), str(row["dropped"]), reasons)
    out.print(table)
