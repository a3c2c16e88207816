import numpy as np
import pytest

from armfleet.data import GenerateConfig, TargetConfig, generate


@pytest.fixture(scope="session")
def small_dataset():
    """10 variants per platform x 100 shared targets (the dataset tests' fleet)."""
    return generate(GenerateConfig(per_platform=10, seed=3, targets=TargetConfig(count=100)))


@pytest.fixture
def rng():
    return np.random.default_rng(0)
