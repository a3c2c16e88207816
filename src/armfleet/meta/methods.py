"""The meta-learners: ours (Sec. IV-B, Eq. 4), MAML (Eq. 3), VERSA and AVI (Sec. V-B), as pure functions.

Notation: a task is one robot; its support set (5 demonstrations) is (alpha_s, tau_s), its query set
(alpha_q, tau_q); L(phi, D) is :func:`armfleet.models.decoder.trajectory_loss` (negative Gaussian
log-likelihood of the 938-parameter decoder, up to a constant).

* ours:  z ~ q_psi(z | tau_s) (encoder 490 -> 128 -> 64 -> 32 -> 2-D Gaussian), phi = p_varphi(z)
  (2 -> 32 -> 64 -> 128 -> 256 -> 938), theta = phi - lambda grad_phi L(phi, support) (one step, learnable
  lambda, differentiated through: second order); loss (Eq. 4) = L(theta, query) + beta KL(q_psi || N(0, I)).
* maml:  theta = phi_0 - lambda grad L(phi_0, support); loss = L(theta, query) (Eq. 3).
* versa: z ~ q_psi(z | tau_s); one platform-independent decoder of [alpha, z] (8 -> 8 -> 98); loss =
  L(query) + beta KL.
* avi:   ours without the gradient step: theta = phi = p_varphi(z).

Every method exposes ``init(key) -> params`` and ``adapt(params, support, key) -> (state, kl)``, where the
state is what ``predict(params, state, alpha)`` decodes with (theta, or z for VERSA).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from armfleet.errors import ConfigError
from armfleet.models.decoder import ALPHA_DIM, OUT, decode, init_decoder, n_params, trajectory_loss
from armfleet.models.mlp import gaussian_kl, init_mlp, mlp

METHODS = ("ours", "maml", "versa", "avi")
Z_DIM = 2
SHOTS = 5


@dataclasses.dataclass(frozen=True)
class MethodConfig:
    method: str = "ours"
    inner_lr: float = 0.1
    first_order: bool = False
    encoder: tuple[int, ...] = (128, 64, 32)
    hypernet: tuple[int, ...] = (32, 64, 128, 256)

    def __post_init__(self):
        if self.method not in METHODS:
            raise ConfigError(f"unknown method {self.method!r}: choose one of {', '.join(METHODS)}")


class Support(NamedTuple):
    """alpha (K, 6), tau (K, 98): K demonstrations of one robot."""

    alpha: jax.Array
    tau: jax.Array


def init(key: jax.Array, cfg: MethodConfig) -> dict:
    """Meta-parameters of ``cfg.method``."""
    k_enc, k_hyp, k_dec = jax.random.split(key, 3)
    params: dict = {}
    if cfg.method in ("ours", "avi", "versa"):
        params["encoder"] = init_mlp(k_enc, (SHOTS * OUT, *cfg.encoder, 2 * Z_DIM))
    if cfg.method in ("ours", "avi"):
        hyper = init_mlp(k_hyp, (Z_DIM, *cfg.hypernet, n_params()), scale=0.1)
        hyper[-1]["b"] = init_decoder(k_dec)  # generated decoders start near a He-initialised one
        params["hypernet"] = hyper
    if cfg.method == "maml":
        params["phi"] = init_decoder(k_dec)
    if cfg.method == "versa":
        params["decoder"] = init_decoder(k_dec, ALPHA_DIM + Z_DIM)
    if cfg.method in ("ours", "maml"):
        params["inner_lr"] = jnp.asarray(cfg.inner_lr)
    return params


def _latent(params, support: Support, key):
    out = mlp(params["encoder"], support.tau.reshape(-1))
    mean, log_var = out[:Z_DIM], jnp.clip(out[Z_DIM:], -10.0, 4.0)
    z = mean + jnp.exp(0.5 * log_var) * jax.random.normal(key, mean.shape)
    return z, mean, log_var


def encode_task(params, support: Support):
    """Mean and log-variance of q_psi(z | support) (the latent-space picture, Fig. 7)."""
    out = mlp(params["encoder"], support.tau.reshape(-1))
    return out[:Z_DIM], out[Z_DIM:]


def inner_step(phi, lr, support: Support, first_order: bool = False):
    """theta = phi - lr * grad_phi L(phi, support); ``first_order`` stops the gradient through grad L."""
    grad = jax.grad(trajectory_loss)(phi, support.alpha, support.tau)
    if first_order:
        grad = jax.lax.stop_gradient(grad)
    return phi - lr * grad


def adapt(params: dict, support: Support, key: jax.Array, cfg: MethodConfig):
    """Task state (theta (938,) or z (2,)) and KL term for one support set and one latent sample."""
    if cfg.method == "maml":
        return inner_step(params["phi"], params["inner_lr"], support, cfg.first_order), jnp.zeros(())
    z, mean, log_var = _latent(params, support, key)
    kl = gaussian_kl(mean, log_var)
    if cfg.method == "versa":
        return z, kl
    phi = mlp(params["hypernet"], z)
    if cfg.method == "avi":
        return phi, kl
    return inner_step(phi, params["inner_lr"], support, cfg.first_order), kl


def predict(params: dict, state: jax.Array, alpha: jax.Array, cfg: MethodConfig) -> jax.Array:
    """Normalised trajectories (..., 98) for alpha (..., 6) under an adapted state."""
    if cfg.method == "versa":
        z = jnp.broadcast_to(state, alpha.shape[:-1] + (Z_DIM,))
        return decode(params["decoder"], jnp.concatenate([alpha, z], axis=-1))
    return decode(state, alpha)


def task_loss(params, support: Support, query: Support, query_weight, key, cfg: MethodConfig, beta: float):
    """Outer loss of one task: L(adapted, query) + beta KL (Eq. 4; MAML's Eq. 3 has no KL)."""
    state, kl = adapt(params, support, key, cfg)
    err = jnp.mean((predict(params, state, query.alpha, cfg) - query.tau) ** 2, axis=-1)
    return jnp.sum(err * query_weight) / jnp.maximum(jnp.sum(query_weight), 1.0) + beta * kl


def support_loss(params, state, support: Support, cfg: MethodConfig):
    err = jnp.mean((predict(params, state, support.alpha, cfg) - support.tau) ** 2, axis=-1)
    return jnp.mean(err)


def adapt_samples(params: dict, support: Support, key: jax.Array, cfg: MethodConfig, n: int = 20):
    """n adapted states (n, ...) and their support losses (n,): the j = 20 sampled policies of Sec. V-C.
    MAML has one solution: n copies of it."""
    keys = jax.random.split(key, n)
    states, _ = jax.vmap(lambda k: adapt(params, support, k, cfg))(keys)
    losses = jax.vmap(lambda s: support_loss(params, s, support, cfg))(states)
    return states, losses


__all__ = ["METHODS", "MethodConfig", "Support", "adapt", "adapt_samples", "encode_task", "init", "inner_step",
           "predict", "support_loss", "task_loss", "trajectory_loss"]
