"""EM refinement of the CNN sub-policy with the simulated grasp outcome as reward (Sec. IV-C, as for reaching).

One iteration: ``scenes`` training scenes, ``samples`` latents per scene from pi(alpha | image) =
N(CNN mean, (out_std exp(log_std))^2), each decoded by the reference decoder and picked in MuJoCo on the reference
robot;
reward r = success - ``error_weight`` x (grasp-point error in m, float64 FK at the last command); E-step weights
softmax(r / eta) per scene with KL(w || uniform) = ``kl_bound`` (:func:`armfleet.policy.train.em_weights`);
M-step: ``m_steps`` Adam steps on the weighted negative log-likelihood of the samples.
"""

from __future__ import annotations

import dataclasses
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import optax

from armfleet.errors import ConfigError
from armfleet.models.decoder import decode
from armfleet.picking.cnn import cnn_mean, log_prob, preprocess
from armfleet.picking.ik import lift_motion
from armfleet.picking.sim import PickSim
from armfleet.policy.train import em_weights
from armfleet.rollout import executed_commands


@dataclasses.dataclass(frozen=True)
class PickEMConfig:
    """EM of the picking sub-policy; ``iterations`` 0 keeps the supervised CNN."""

    iterations: int = 8
    scenes: int = 16
    samples: int = 8
    kl_bound: float = 1.0
    m_steps: int = 10
    learning_rate: float = 3e-4
    error_weight: float = 20.0

    def __post_init__(self):
        if self.iterations < 0 or self.scenes < 1 or self.samples < 2:
            raise ConfigError(f"invalid picking EM config {self}")
        if not 0 < self.kl_bound < np.log(self.samples):
            raise ConfigError(f"kl_bound must be in (0, log samples), got {self.kl_bound}")


@partial(jax.jit, static_argnums=1)
def _weights(rewards, kl_bound: float):
    """E-step weights (K, M) per scene (column) of rewards (K, M)."""
    return jax.vmap(em_weights, in_axes=(1, None), out_axes=1)(rewards, kl_bound)


def train_em(params: dict, phi, robot, scenes, images, *, key: jax.Array, cfg: PickEMConfig = PickEMConfig(),
             log=None) -> dict:
    """Refine the CNN ``params`` on ``robot`` (the reference) through its decoder ``phi`` on training ``scenes``
    with ``images`` (N, 92, 184, 3)."""
    opt = optax.adam(cfg.learning_rate)
    state = opt.init(params)
    phi = jnp.asarray(phi)
    goals_all = np.array([s.grasp_point for s in scenes])

    @jax.jit
    def adam_step(params, state, x, alpha, weights):
        def nll(p):
            return -jnp.sum(weights * log_prob(p, x, alpha)) / x.shape[0]

        updates, state = opt.update(jax.grad(nll)(params), state, params)
        return optax.apply_updates(params, updates), state

    def m_step(params, state, x, alpha, weights):
        # a Python loop of jitted steps: the same steps inside one lax.fori_loop ran about 30x slower on the CPU
        # (XLA's convolution gradients inside a while loop; measured 104 s against about 3 s for 10 steps)
        for _ in range(cfg.m_steps):
            params, state = adam_step(params, state, x, alpha, weights)
        return params, state

    for it in range(cfg.iterations):
        k_pick, k_alpha = jax.random.split(jax.random.fold_in(key, it))
        idx = np.asarray(jax.random.choice(k_pick, len(scenes), (cfg.scenes,), replace=False))
        x = preprocess(images[idx])
        mean = cnn_mean(params, x)
        std = params["out_std"] * jnp.exp(params["log_std"])
        alpha = mean + std * jax.random.normal(k_alpha, (cfg.samples, *mean.shape))
        tau = np.asarray(jax.vmap(lambda a: decode(phi, a))(alpha), np.float64)  # (K, M, 98)
        commands = executed_commands(robot, tau)  # (K, M, 14, 7)
        rewards = np.empty((cfg.samples, cfg.scenes))
        successes = []
        for m, i in enumerate(idx):
            sim = PickSim(robot, scenes[i])
            lifts = lift_motion(robot, commands[:, m, -1])
            errors = np.linalg.norm(robot.fk(commands[:, m, -1]) - goals_all[i], axis=-1)
            for k in range(cfg.samples):
                ok = sim.run(commands[k, m], lifts[k]).success
                successes.append(ok)
                rewards[k, m] = float(ok) - cfg.error_weight * errors[k]
        weights = _weights(jnp.asarray(rewards, jnp.float32), cfg.kl_bound)
        params, state = m_step(params, state, x, alpha, weights)
        if log is not None:
            log({"iteration": it, "sample_success": float(np.mean(successes)), "mean_reward": float(rewards.mean())})
    return params
