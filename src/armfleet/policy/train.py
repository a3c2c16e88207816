"""Training the sub-policy on the reference robot: EM policy search, or a supervised alternative.

EM (after Ghadirzadeh et al. 2020, arXiv 2007.13134), one iteration:

1. draw G goals g_i uniformly in the workspace box and K latents alpha_ik ~ pi_theta(. | g_i);
2. execute: tau_ik = decode(phi_ref, alpha_ik), the tool position p_ik = FK(last command of tau_ik, clipped to
   the joint limits as the position controller does: :func:`armfleet.rollout.jax_executor`) on the
   reference robot; reward r_ik = -||p_ik - g_i|| (m);
3. E-step: w_ik = softmax_k(r_ik / eta_i), the temperature eta_i found by bisection so that
   KL(w_i || uniform) = epsilon (a trust region: the re-weighted sample distribution stays within epsilon nats
   of the current policy's);
4. M-step: theta <- argmax sum_ik w_ik log pi_theta(alpha_ik | g_i) (weighted maximum likelihood), by
   ``m_steps`` Adam steps on the mean network and the log standard deviation.

Supervised: regress the policy mean on the VAE-encoder mean of the reference trajectory that reaches each goal.
"""

from __future__ import annotations

import dataclasses
from functools import partial
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
import optax

from armfleet.errors import ConfigError
from armfleet.models.decoder import decode
from armfleet.policy.subpolicy import init_policy, log_prob, policy_mean, sample
from armfleet.rollout import box_features, features, jax_executor
from armfleet.rollout import reaching_errors as executed_errors


@dataclasses.dataclass(frozen=True)
class PolicyConfig:
    algo: Literal["em", "supervised"] = "em"
    iterations: int = 300
    goals_per_iteration: int = 64
    samples_per_goal: int = 32
    kl_bound: float = 1.0
    m_steps: int = 20
    learning_rate: float = 3e-3
    supervised_steps: int = 3000
    start_log_std: float = -2.0

    def __post_init__(self):
        if self.algo not in ("em", "supervised"):
            raise ConfigError(f"unknown policy algorithm {self.algo!r}: choose em or supervised")
        for name in ("iterations", "goals_per_iteration", "samples_per_goal", "m_steps", "supervised_steps"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"policy {name} must be a whole number >= 1, got {value}")
        if not 0 < self.learning_rate < 1:
            raise ConfigError(f"policy learning_rate {self.learning_rate} must be in (0, 1)")
        if not 0 < self.kl_bound < np.log(self.samples_per_goal):
            raise ConfigError(f"kl_bound must be in (0, log samples_per_goal), got {self.kl_bound}")


def em_weights(rewards: jax.Array, kl_bound: float) -> jax.Array:
    """E-step weights (K,) for rewards (K,): softmax(r / eta) with KL(w || uniform) = kl_bound (bisection)."""
    k = rewards.shape[-1]
    r = rewards - jnp.max(rewards)

    def kl(log_eta):
        w = jax.nn.softmax(r / jnp.exp(log_eta))
        return jnp.sum(w * jnp.log(k * w + 1e-30))

    def body(_, bounds):
        lo, hi = bounds
        mid = 0.5 * (lo + hi)
        too_greedy = kl(mid) > kl_bound  # KL falls as eta grows
        return jnp.where(too_greedy, mid, lo), jnp.where(too_greedy, hi, mid)

    lo, hi = jax.lax.fori_loop(0, 50, body, (jnp.log(1e-8), jnp.log(1e3)))
    return jax.nn.softmax(r / jnp.exp(0.5 * (lo + hi)))


def policy_errors(policy: dict, phi, robot, goals, box) -> np.ndarray:
    """Float64 reaching errors (G,) m of the policy mean through decoder ``phi`` on ``robot`` for goals (G, 3)
    (:func:`armfleet.rollout.reaching_errors`)."""
    alpha = policy_mean(policy, box_features(goals, box))
    return executed_errors(robot, np.asarray(decode(jnp.asarray(phi), alpha), dtype=np.float64), goals)


def train_em(phi, robot, box, *, key: jax.Array, cfg: PolicyConfig = PolicyConfig(), log=None,
             start: dict | None = None) -> dict:
    """EM policy search (module docstring) on ``robot`` with decoder ``phi``; box = (centre, half extents).

    ``start``: a policy to refine (the supervised one), whose standard deviation is reset to
    ``exp(cfg.start_log_std)`` so that EM searches near the latents the VAE encoder produces. From a random
    start EM finds latents that reach the goals through the reference decoder but lie off the encoder's
    manifold, where robot-specific decoders trained on consistent latents are undefined (measured: oracle
    decoders of test robots then miss by 20-28 cm against 1.6-1.7 cm from the supervised policy).
    """
    center, half = (jnp.asarray(b, jnp.float32) for b in box)
    execute = jax_executor(robot)
    phi = jnp.asarray(phi)
    opt = optax.adam(cfg.learning_rate)
    k_init, k_run = jax.random.split(key)
    policy = init_policy(k_init) if start is None else {
        "mean": start["mean"], "log_std": jnp.full_like(start["log_std"], cfg.start_log_std)}
    state = opt.init(policy)

    @partial(jax.jit, donate_argnums=(0, 1))
    def iteration(policy, state, k):
        k_goal, k_alpha = jax.random.split(k)
        goals = center + half * jax.random.uniform(k_goal, (cfg.goals_per_iteration, 3), minval=-1, maxval=1)
        feats = features(goals, center, half)
        alpha = sample(policy, feats, k_alpha, cfg.samples_per_goal)  # (K, G, 6)
        reward = -jnp.linalg.norm(execute(phi, alpha) - goals, axis=-1)  # (K, G)
        weights = jax.vmap(em_weights, in_axes=(1, None), out_axes=1)(reward, cfg.kl_bound)

        def nll(p):
            return -jnp.sum(weights * log_prob(p, feats, alpha)) / cfg.goals_per_iteration

        def m_step(_, carry):
            p, s = carry
            updates, s = opt.update(jax.grad(nll)(p), s)
            return optax.apply_updates(p, updates), s

        policy, state = jax.lax.fori_loop(0, cfg.m_steps, m_step, (policy, state))
        return policy, state, jnp.mean(reward)

    for i in range(cfg.iterations):
        policy, state, reward = iteration(policy, state, jax.random.fold_in(k_run, i))
        if log is not None:
            log({"iteration": i, "mean_reward_m": float(reward)})
    return policy


def train_supervised(goals, alphas, box, *, key: jax.Array, cfg: PolicyConfig = PolicyConfig(), log=None) -> dict:
    """Regress the policy mean on target latents: goals (N, 3) -> alphas (N, 6), mean squared error."""
    feats = box_features(goals, box)
    alphas = jnp.asarray(alphas, jnp.float32)
    policy = init_policy(key)
    opt = optax.adam(cfg.learning_rate)
    state = opt.init(policy)

    @jax.jit
    def step(policy, state):
        loss, grads = jax.value_and_grad(lambda p: jnp.mean((policy_mean(p, feats) - alphas) ** 2))(policy)
        updates, state = opt.update(grads, state)
        return optax.apply_updates(policy, updates), state, loss

    for i in range(cfg.supervised_steps):
        policy, state, loss = step(policy, state)
        if log is not None and (i % 200 == 0 or i == cfg.supervised_steps - 1):
            log({"step": i, "loss": float(loss)})
    return policy
