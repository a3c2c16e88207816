"""Evaluation: the paper's scenarios, reaching errors with 95% CIs, the reproduce pipeline and its report."""

from armfleet.eval.metrics import coverage90, executed_ends, mean_ci95, reaching_errors
from armfleet.eval.reproduce import PRESETS, ReproduceConfig, reproduce, summarize_scenario
from armfleet.eval.scenarios import SCENARIOS, Split, labels, novel_robots, splits

__all__ = ["PRESETS", "SCENARIOS", "ReproduceConfig", "Split", "coverage90", "executed_ends", "labels", "mean_ci95",
           "novel_robots", "reaching_errors", "reproduce", "splits", "summarize_scenario"]
