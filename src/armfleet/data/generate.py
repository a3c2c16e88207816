"""Generate the reaching-trajectory dataset: fleet -> shared targets -> IK -> trajectories -> checks."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import numpy as np

import armfleet
from armfleet.data.dataset import FORMAT, FORMAT_VERSION, Dataset
from armfleet.data.targets import TargetConfig, sample_targets
from armfleet.errors import ConfigError
from armfleet.planning.collision import OK, REASONS
from armfleet.planning.planner import PLANNERS, plan_fleet
from armfleet.planning.rrt import RRTConfig
from armfleet.planning.trajectory import TrajectoryConfig
from armfleet.robots.ik import IKConfig, solve_ik
from armfleet.robots.platforms import PLATFORMS, check_platform, make_fleet


@dataclasses.dataclass(frozen=True)
class GenerateConfig:
    """One dataset. The paper's: 4 platforms x 100 variants, 200 shared targets."""

    platforms: tuple[str, ...] = PLATFORMS
    per_platform: int = 100
    scale_range: tuple[float, float] = (0.8, 1.2)
    seed: int = 0
    planner: str = "auto"
    targets: TargetConfig = TargetConfig()
    ik: IKConfig = IKConfig()
    trajectory: TrajectoryConfig = TrajectoryConfig()
    rrt: RRTConfig = RRTConfig()

    def __post_init__(self):
        if not self.platforms:
            raise ConfigError("no platforms given: name at least one of " + ", ".join(PLATFORMS))
        for p in self.platforms:
            check_platform(p)
        if len(set(self.platforms)) != len(self.platforms):
            raise ConfigError(f"platforms {','.join(self.platforms)} name one twice: robot names would repeat; "
                              "list each platform once")
        if isinstance(self.per_platform, bool) or not isinstance(self.per_platform, int) or self.per_platform < 1:
            raise ConfigError(f"--per-platform {self.per_platform} must be at least 1")
        if self.planner not in PLANNERS:
            raise ConfigError(f"unknown planner {self.planner!r}: choose one of {', '.join(PLANNERS)}")


def to_jsonable(obj):
    """A (nested) dataclass config as plain JSON values."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (tuple, list)):
        return [to_jsonable(v) for v in obj]
    return obj


def plan_robots(robots, targets, cfg: GenerateConfig, *, progress=None) -> dict:
    """Trajectories of ``robots`` to ``targets`` (N, 3): the arrays of a :class:`Dataset` (a pure work unit of
    its inputs and ``cfg.seed``; IK restarts draw from per-robot keys)."""
    key = jax.random.PRNGKey(cfg.seed)
    if progress:
        progress("inverse kinematics", 0, len(robots))
    goals, ik_error = solve_ik(robots, targets, key=jax.random.fold_in(key, 2), cfg=cfg.ik)
    ik_ok = ik_error <= cfg.ik.tolerance
    if progress:
        progress("inverse kinematics", len(robots), len(robots))
    trajectories, reason, planner = plan_fleet(
        robots, goals, ik_ok, planner=cfg.planner, traj=cfg.trajectory, rrt=cfg.rrt,
        progress=(lambda done: progress("trajectories", done, len(robots))) if progress else None,
    )
    end_positions = np.stack([r.fk(trajectories[i, :, -1]) for i, r in enumerate(robots)])
    end_error = np.linalg.norm(end_positions - targets[None], axis=-1)
    valid = (reason == OK) & (end_error <= cfg.ik.tolerance)
    return {"trajectories": trajectories, "end_positions": end_positions, "valid": valid, "reason": reason,
            "planner": planner, "ik_error": ik_error}


def generate(cfg: GenerateConfig, *, progress: Callable[[str, int, int], None] | None = None) -> Dataset:
    """Build the dataset of ``cfg``. ``progress(stage, done, total)`` reports the stages."""
    robots = make_fleet(cfg.platforms, cfg.per_platform, cfg.seed, scale_range=cfg.scale_range)
    targets = sample_targets(cfg.targets, key=jax.random.fold_in(jax.random.PRNGKey(cfg.seed), 1))
    arrays = plan_robots(robots, targets, cfg, progress=progress)
    manifest = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "armfleet_version": armfleet.__version__,
        "seed": cfg.seed,
        "config": to_jsonable(cfg),
        "reasons": list(REASONS),
        "planners": {"-1": "none", "0": "straight", "1": "rrt"},
        "robots": [r.name for r in robots],
    }
    return Dataset(robots=robots, targets=targets, manifest=manifest, **arrays)


def count_outcomes(platforms: list[str], valid, reason, planner, ik_error, *, tolerance: float = 1e-3) -> dict:
    """Per platform, the counts behind :func:`summarize` for robots with these ``platforms`` and their (R, N)
    outcome arrays; counts of disjoint sets of robots add up (:func:`merge_counts`), so a sharded run summarises
    without holding the data."""
    counts = {}
    platforms = np.asarray(platforms)
    for p in dict.fromkeys(platforms.tolist()):
        sel = platforms == p
        r, pl = reason[sel], planner[sel]
        counts[p] = {
            "robots": int(sel.sum()), "pairs": int(r.size),
            "ik_ok": int((ik_error[sel] <= tolerance).sum()),
            "straight": int(((pl == 0) & (r == OK)).sum()), "rrt": int(((pl == 1) & (r == OK)).sum()),
            "valid": int(valid[sel].sum()), "dropped": int((~valid[sel]).sum()),
            "drop_reasons": {REASONS[c]: int((r == c).sum()) for c in np.unique(r) if c != OK},
        }
    return counts


def merge_counts(total: dict, more: dict) -> dict:
    """``total`` plus ``more`` (both from :func:`count_outcomes`), platform by platform."""
    out = {p: dict(c, drop_reasons=dict(c["drop_reasons"])) for p, c in total.items()}
    for p, c in more.items():
        if p not in out:
            out[p] = dict(c, drop_reasons=dict(c["drop_reasons"]))
            continue
        for k, v in c.items():
            if k == "drop_reasons":
                for reason, n in v.items():
                    out[p]["drop_reasons"][reason] = out[p]["drop_reasons"].get(reason, 0) + n
            else:
                out[p][k] += v
    return out


def summary_rows(counts: dict) -> list[dict]:
    """Per platform: robots, IK success, planner use, valid and dropped trajectories, reasons of the drops."""
    return [{"platform": p, "robots": c["robots"], "ik_success": c["ik_ok"] / c["pairs"], "straight": c["straight"],
             "rrt": c["rrt"], "valid": c["valid"], "dropped": c["dropped"], "drop_reasons": c["drop_reasons"]}
            for p, c in counts.items()]


def summarize(ds: Dataset) -> list[dict]:
    """Per platform: robots, IK success, planner use, valid and dropped trajectories, reasons of the drops."""
    return summary_rows(count_outcomes([r.platform for r in ds.robots], ds.valid, ds.reason, ds.planner,
                                       ds.ik_error))
