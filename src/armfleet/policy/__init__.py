"""The sub-policy pi(alpha | goal) and its training (EM policy search or supervised)."""

from armfleet.policy.subpolicy import features, init_policy, log_prob, policy_mean, sample
from armfleet.policy.train import PolicyConfig, em_weights, reaching_errors, train_em, train_supervised

__all__ = ["PolicyConfig", "em_weights", "features", "init_policy", "log_prob", "policy_mean", "reaching_errors",
           "sample", "train_em", "train_supervised"]
