"""Meta-learning: consistent action latents, the four meta-learners, and meta-training."""

from armfleet.meta.baselines import best_sample, train_oracle
from armfleet.meta.latents import consistent_latents, task_data
from armfleet.meta.methods import (METHODS, MethodConfig, Support, adapt, adapt_samples, encode_task, init,
                                   inner_step, predict, support_loss, task_loss)
from armfleet.meta.train import (TaskData, TrainConfig, make_step, meta_train, meta_train_runs, query_size,
                                 sample_tasks, train_step_runs)

__all__ = ["METHODS", "MethodConfig", "Support", "TaskData", "TrainConfig", "adapt", "adapt_samples", "best_sample",
           "consistent_latents", "encode_task", "init", "inner_step", "make_step", "meta_train", "meta_train_runs", "predict", "query_size",
           "sample_tasks", "support_loss", "task_data", "task_loss", "train_oracle", "train_step_runs"]
