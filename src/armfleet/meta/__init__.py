"""Meta-learning: consistent action latents, the meta-learners (the paper's four and blr), and meta-training."""

from armfleet.meta.baselines import OracleConfig, best_sample, train_oracle
from armfleet.meta.latents import consistent_latents, task_data
from armfleet.meta.methods import (METHODS, PAPER_METHODS, REGISTRY, Method, MethodConfig, Nominal, Support,
                                   blr_loo_miss, blr_loo_noise_scale, blr_posterior, blr_task_ratio, blr_noise_scale,
                                   blr_predictive_nll, blr_sample, blr_task_space, EndTarget, end_loss,
                                   end_noise, Workspace,
                                   decode_many, adapt, adapt_policies, adapt_samples, encode_task, init,
                                   inner_step, predict, predict_many, support_loss, task_loss)
from armfleet.meta.train import (CalibrationConfig, Draw, Resume, TaskData, TrainConfig, calibrate_runs, draw_robots,
                                 init_runs, make_step, meta_train, meta_train_runs, padded_ids, query_size,
                                 run_params, sample_tasks,
                                 schedule_steps, step_config, step_ids, train_step_runs)

__all__ = ["CalibrationConfig", "calibrate_runs", "EndTarget", "end_loss", "OracleConfig", "blr_loo_miss",
           "blr_loo_noise_scale", "blr_noise_scale", "blr_task_ratio", "Nominal",
           "blr_predictive_nll",
           "blr_sample", "blr_task_space", "end_noise", "Workspace", "METHODS", "PAPER_METHODS", "REGISTRY", "adapt",
           "adapt_policies", "adapt_samples",
           "best_sample", "blr_posterior",
           "consistent_latents", "decode_many", "encode_task", "init", "inner_step", "make_step", "meta_train",
           "meta_train_runs", "Method", "MethodConfig", "predict", "predict_many", "query_size", "Resume",
           "sample_tasks", "Support", "support_loss", "task_data", "task_loss", "TaskData", "train_oracle",
           "train_step_runs", "TrainConfig", "Draw", "draw_robots", "padded_ids", "schedule_steps",
           "step_config", "step_ids", "init_runs", "run_params"]
