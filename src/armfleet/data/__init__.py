"""Data: shared targets, dataset generation, and the on-disk dataset format."""

from armfleet.data.dataset import Dataset, load_dataset
from armfleet.data.generate import GenerateConfig, generate, plan_robots, summarize, to_jsonable
from armfleet.data.targets import TargetConfig, sample_targets

__all__ = ["Dataset", "GenerateConfig", "TargetConfig", "generate", "load_dataset", "plan_robots", "sample_targets",
           "summarize", "to_jsonable"]
