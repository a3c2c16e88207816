"""Full-size runs, deselected by the Quick start command (`-m 'not slow'`): `python -m pytest -m slow`."""

import numpy as np
import pytest

from armfleet.data import GenerateConfig, generate
from armfleet.robots import PLATFORMS


@pytest.mark.slow
def test_default_dataset_ik_success_and_validity():
    """The paper's 400 robots x 200 targets: IK success >= 99% per platform, valid ends within 1 mm."""
    ds = generate(GenerateConfig())
    assert ds.trajectories.shape == (400, 200, 14, 7)
    platforms = np.array([r.platform for r in ds.robots])
    for p in PLATFORMS:
        assert (ds.ik_error[platforms == p] <= 1e-3).mean() >= 0.99, p
    err = np.linalg.norm(ds.end_positions - ds.targets[None], axis=-1)
    assert err[ds.valid].max() <= 1e-3
    assert ds.valid.mean() > 0.98
