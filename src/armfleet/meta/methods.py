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
* blr:   beyond the paper: ours with the gradient step replaced by the exact Bayesian posterior of the
  decoder's last layer given the support set (:func:`blr_posterior`); loss = L(posterior mean, query) + beta KL.

Every method is a :class:`Method` in :data:`REGISTRY`: ``init(key, cfg) -> params``,
``adapt(params, support, key, cfg) -> (state, kl)``, where the state is what ``predict(params, state, alpha)``
decodes with (theta, or z for VERSA).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from armfleet.errors import ConfigError
from armfleet.models.decoder import ALPHA_DIM, OUT, decode, init_decoder, n_params, trajectory_loss
from armfleet.models.mlp import gaussian_kl, init_mlp, mlp

METHODS = ("ours", "maml", "versa", "avi", "blr")
#: the methods of the paper's tables (the default of `armfleet reproduce`)
PAPER_METHODS = ("ours", "maml", "versa", "avi")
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
        if not (0 < self.inner_lr < float("inf")):
            raise ConfigError(f"inner_lr must be a positive number, got {self.inner_lr}")
        for name in ("encoder", "hypernet"):
            sizes = getattr(self, name)
            if not sizes or any(not isinstance(n, int) or isinstance(n, bool) or n < 1 for n in sizes):
                raise ConfigError(f"{name} must list positive layer sizes, got {sizes}")


class Support(NamedTuple):
    """alpha (K, 6), tau (K, 98): K demonstrations of one robot."""

    alpha: jax.Array
    tau: jax.Array


def _inner_lr(cfg: MethodConfig) -> dict:
    return {"inner_lr": jnp.asarray(cfg.inner_lr)}


def _init_encoder(key, cfg: MethodConfig) -> dict:
    return {"encoder": init_mlp(key, (SHOTS * OUT, *cfg.encoder, 2 * Z_DIM))}


def _init_hypernet(k_hyp, k_dec, cfg: MethodConfig) -> dict:
    hyper = init_mlp(k_hyp, (Z_DIM, *cfg.hypernet, n_params()), scale=0.1)
    hyper[-1]["b"] = init_decoder(k_dec)  # generated decoders start near a He-initialised one
    return {"hypernet": hyper}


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


def _generated(params, support: Support, key, cfg=None):
    """phi = p_varphi(z), z ~ q_psi(z | support), and KL(q_psi || N(0, I))."""
    z, mean, log_var = _latent(params, support, key)
    return mlp(params["hypernet"], z), gaussian_kl(mean, log_var)


# ----------------------------------------------------------------------------------------- the methods
# Every init splits its key into (encoder, hypernetwork, decoder) keys, and each part uses its own one: the same
# key gives every method the same encoder, and the initialisations of the first release are kept bit for bit.
def _ours_init(key, cfg):
    k_enc, k_hyp, k_dec = jax.random.split(key, 3)
    return {**_init_encoder(k_enc, cfg), **_init_hypernet(k_hyp, k_dec, cfg), **_inner_lr(cfg)}


def _ours_adapt(params, support, key, cfg):
    phi, kl = _generated(params, support, key, cfg)
    return inner_step(phi, params["inner_lr"], support, cfg.first_order), kl


def _maml_init(key, cfg):
    return {"phi": init_decoder(jax.random.split(key, 3)[2]), **_inner_lr(cfg)}


def _maml_adapt(params, support, key, cfg):
    return inner_step(params["phi"], params["inner_lr"], support, cfg.first_order), jnp.zeros(())


def _versa_init(key, cfg):
    k_enc, _, k_dec = jax.random.split(key, 3)
    return {**_init_encoder(k_enc, cfg), "decoder": init_decoder(k_dec, ALPHA_DIM + Z_DIM)}


def _versa_adapt(params, support, key, cfg):
    z, mean, log_var = _latent(params, support, key)
    return z, gaussian_kl(mean, log_var)


def _versa_predict(params, state, alpha, cfg):
    z = jnp.broadcast_to(state, alpha.shape[:-1] + (Z_DIM,))
    return decode(params["decoder"], jnp.concatenate([alpha, z], axis=-1))


def _avi_init(key, cfg):
    k_enc, k_hyp, k_dec = jax.random.split(key, 3)
    return {**_init_encoder(k_enc, cfg), **_init_hypernet(k_hyp, k_dec, cfg)}


def _decoder_predict(params, state, alpha, cfg):
    return decode(state, alpha)


def _blr_init(key, cfg):
    return {**_avi_init(key, cfg),
            "log_prior_precision": jnp.asarray(0.0), "log_noise": jnp.asarray(-4.0)}


def blr_posterior(phi, support: Support, log_prior_precision, log_noise):
    """The exact Gaussian posterior of the decoder's last layer given the support set (method ``blr``).

    The decoder is tau = [h(alpha), 1] W, h(alpha) = relu(alpha W1 + b1) (8 features), W = [W2; b2] (9 x 98):
    linear in W. With the prior W ~ N(W0, (1/lambda) I) per output column, W0 the generated (p_varphi(z))
    last layer, and the likelihood tau_k ~ N(H_k W, sigma^2 I) of the K support trajectories (H: K x 9),
    the posterior is Gaussian with the same 9 x 9 precision for every column,

        A = lambda I + H^T H / sigma^2,      M = A^{-1} (lambda W0 + H^T T / sigma^2),

    i.e. ridge regression toward W0 (Bayesian linear regression). A 9 x 9 solve per task, differentiable:
    lambda = exp(log_prior_precision) and sigma^2 = exp(log_noise) are meta-learned through it.
    Returns the posterior mean parameters theta (938,) (W1, b1 as generated, [W2; b2] = M) and A (9, 9).
    """
    from armfleet.models.decoder import HIDDEN, unflatten

    w1, b1, w2, b2 = unflatten(phi)
    h = jax.nn.relu(support.alpha @ w1 + b1)
    h = jnp.concatenate([h, jnp.ones((h.shape[0], 1), h.dtype)], axis=1)  # (K, 9)
    w0 = jnp.concatenate([w2, b2[None]], axis=0)  # (9, 98)
    lam, noise = jnp.exp(log_prior_precision), jnp.exp(log_noise)
    a = lam * jnp.eye(HIDDEN + 1) + h.T @ h / noise
    m = jnp.linalg.solve(a, lam * w0 + h.T @ support.tau / noise)
    theta = jnp.concatenate([w1.ravel(), b1, m[:-1].ravel(), m[-1]])
    return theta, a


def _blr_adapt(params, support, key, cfg):
    phi, kl = _generated(params, support, key)
    theta, _ = blr_posterior(phi, support, params["log_prior_precision"], params["log_noise"])
    return theta, kl


class Method(NamedTuple):
    """One meta-learner as pure functions (Optax's init/update style): ``init(key, cfg) -> params``,
    ``adapt(params, support, key, cfg) -> (state, kl)``, ``predict(params, state, alpha, cfg) -> tau``.
    ``task_latent``: it encodes the support set into z (Fig. 7, out-of-distribution warnings);
    ``single_solution``: adapting gives one state whatever the key (MAML), so one sample is enough."""

    init: object
    adapt: object
    predict: object
    task_latent: bool
    single_solution: bool


#: the registry of meta-learners: the paper's four, and ``blr`` (beyond the paper: a closed-form Bayesian
#: last-layer step in place of ours' gradient step, :func:`blr_posterior`)
REGISTRY: dict[str, Method] = {
    "ours": Method(_ours_init, _ours_adapt, _decoder_predict, task_latent=True, single_solution=False),
    "maml": Method(_maml_init, _maml_adapt, _decoder_predict, task_latent=False, single_solution=True),
    "versa": Method(_versa_init, _versa_adapt, _versa_predict, task_latent=True, single_solution=False),
    "avi": Method(_avi_init, _generated, _decoder_predict, task_latent=True, single_solution=False),
    "blr": Method(_blr_init, _blr_adapt, _decoder_predict, task_latent=True, single_solution=False),
}


def init(key: jax.Array, cfg: MethodConfig) -> dict:
    """Meta-parameters of ``cfg.method``."""
    return REGISTRY[cfg.method].init(key, cfg)


def adapt(params: dict, support: Support, key: jax.Array, cfg: MethodConfig):
    """Task state (theta (938,) or z (2,)) and KL term for one support set and one latent sample."""
    return REGISTRY[cfg.method].adapt(params, support, key, cfg)


def predict(params: dict, state: jax.Array, alpha: jax.Array, cfg: MethodConfig) -> jax.Array:
    """Normalised trajectories (..., 98) for alpha (..., 6) under an adapted state."""
    return REGISTRY[cfg.method].predict(params, state, alpha, cfg)


def task_loss(params, support: Support, query: Support, query_weight, key, cfg: MethodConfig, beta: float):
    """Outer loss of one task: L(adapted, query) + beta KL (Eq. 4; MAML's Eq. 3 has no KL)."""
    state, kl = adapt(params, support, key, cfg)
    err = jnp.mean((predict(params, state, query.alpha, cfg) - query.tau) ** 2, axis=-1)
    return jnp.sum(err * query_weight) / jnp.maximum(jnp.sum(query_weight), 1.0) + beta * kl


def support_loss(params, state, support: Support, cfg: MethodConfig):
    err = jnp.mean((predict(params, state, support.alpha, cfg) - support.tau) ** 2, axis=-1)
    return jnp.mean(err)


def decode_many(phis, alpha) -> np.ndarray:
    """Normalised trajectories (S, G, 98) of S plain decoders phis (S, 938) for latents alpha (G, 6)."""
    return np.asarray(jax.vmap(lambda p: decode(p, jnp.asarray(alpha, jnp.float32)))(jnp.asarray(phis)))


def predict_many(params, states, alpha, cfg: MethodConfig) -> np.ndarray:
    """Normalised trajectories (S, G, 98) of S adapted states (S, ...) for latents alpha (G, 6), as NumPy."""
    return np.asarray(jax.vmap(lambda s: predict(params, s, jnp.asarray(alpha, jnp.float32), cfg))(states))


def adapt_samples(params: dict, support: Support, key: jax.Array, cfg: MethodConfig, n: int = 20):
    """n adapted states (n, ...) and their support losses (n,): the j = 20 sampled policies of Sec. V-C.
    MAML has one solution: n copies of it."""
    keys = jax.random.split(key, n)
    states, _ = jax.vmap(lambda k: adapt(params, support, k, cfg))(keys)
    losses = jax.vmap(lambda s: support_loss(params, s, support, cfg))(states)
    return states, losses


__all__ = ["METHODS", "MethodConfig", "Support", "adapt", "adapt_samples", "encode_task", "init", "inner_step",
           "predict", "predict_many", "support_loss", "task_loss", "trajectory_loss", "REGISTRY", "Method",
           "blr_posterior", "decode_many"]
