"""The sub-policy pi(alpha | goal) and its training (EM policy search or supervised)."""

from armfleet.policy.subpolicy import goal_latents, init_policy, log_prob, policy_mean, sample
from armfleet.policy.train import PolicyConfig, em_weights, policy_errors, train_em, train_supervised

__all__ = ["PolicyConfig", "em_weights", "goal_latents", "init_policy", "log_prob", "policy_errors", "policy_mean",
           "sample", "train_em", "train_supervised"]
