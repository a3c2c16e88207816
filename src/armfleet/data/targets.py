"""Goal positions in the common workspace, shared by every robot of a fleet (consistent trajectories)."""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from armfleet.errors import ConfigError
from armfleet.robots.platforms import WORKSPACE_CENTER


@dataclasses.dataclass(frozen=True)
class TargetConfig:
    """A box of half extents ``half_extents`` (m) around ``center``; ``planar`` puts every target at z = center z
    (the paper's 2-D variant)."""

    count: int = 200
    center: tuple[float, float, float] = tuple(WORKSPACE_CENTER.tolist())
    half_extents: tuple[float, float, float] = (0.10, 0.12, 0.08)
    planar: bool = False

    def __post_init__(self):
        if self.count < 1:
            raise ConfigError(f"the number of targets must be at least 1, got {self.count}")
        if len(self.center) != 3 or len(self.half_extents) != 3 or min(self.half_extents) < 0:
            raise ConfigError(f"invalid workspace box: centre {self.center}, half extents {self.half_extents}")


def sample_targets(cfg: TargetConfig, *, key: jax.Array) -> np.ndarray:
    """``cfg.count`` world-frame goal positions (count, 3), uniform in the workspace box."""
    u = np.asarray(jax.random.uniform(key, (cfg.count, 3), minval=-1.0, maxval=1.0), dtype=np.float64)
    targets = np.asarray(cfg.center) + u * np.asarray(cfg.half_extents)
    if cfg.planar:
        targets[:, 2] = cfg.center[2]
    return targets
