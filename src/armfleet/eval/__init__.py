"""Evaluation: the paper's scenarios, reaching errors with 95% CIs, the reproduce pipeline and its report."""

from armfleet.eval.metrics import mean_ci95, predict_many, reaching_errors
from armfleet.eval.reproduce import PRESETS, ReproduceConfig, reproduce, summarize_scenario
from armfleet.eval.scenarios import SCENARIOS, Split, labels, novel_robots, splits

__all__ = ["PRESETS", "SCENARIOS", "ReproduceConfig", "Split", "labels", "mean_ci95", "novel_robots",
           "predict_many", "reaching_errors", "reproduce", "splits", "summarize_scenario"]
