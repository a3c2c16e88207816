"""Trajectory VAE on the reference robot (Eq. 2).

    max E_{alpha ~ q_u(.|tau)} [log p_v(tau | alpha)] - KL(q_u(alpha | tau) || N(0, I))

implemented as the loss  ||decode(v, alpha) - tau||^2 + beta * KL  per trajectory, alpha = mu + sigma * eps
(reparameterised), i.e. a Gaussian likelihood of variance 1 / (2 beta') per normalised joint value scaled so that
beta weighs the KL. Encoder q_u: MLP 98 -> 64 -> 32 -> 12 (mean and log-variance of a 6-D Gaussian).
Decoder p_v: :mod:`armfleet.models.decoder` (938 parameters).
"""

from __future__ import annotations

import dataclasses
from functools import partial

import jax
import jax.numpy as jnp
import optax

from armfleet.errors import ConfigError
from armfleet.models.decoder import ALPHA_DIM, OUT, decode, init_decoder
from armfleet.models.mlp import gaussian_kl, init_mlp, mlp


@dataclasses.dataclass(frozen=True)
class VAEConfig:
    steps: int = 4000
    learning_rate: float = 3e-3
    beta: float = 1e-3
    encoder: tuple[int, ...] = (64, 32)

    def __post_init__(self):
        if isinstance(self.steps, bool) or not isinstance(self.steps, int) or self.steps < 1:
            raise ConfigError(f"VAE --steps {self.steps} must be a whole number >= 1")
        if not 0 < self.learning_rate < 1 or not 0 <= self.beta < float("inf"):
            raise ConfigError(f"invalid VAE config {self}: learning_rate in (0, 1), beta >= 0")


def init_vae(key: jax.Array, cfg: VAEConfig = VAEConfig()) -> dict:
    k1, k2 = jax.random.split(key)
    encoder = init_mlp(k1, (OUT, *cfg.encoder, 2 * ALPHA_DIM))
    encoder[-1]["b"] = encoder[-1]["b"].at[ALPHA_DIM:].set(-4.0)  # start with little posterior noise
    return {"encoder": encoder, "decoder": init_decoder(k2)}


def encode(params: dict, tau: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Mean and log-variance (..., 6) of q(alpha | tau) for normalised trajectories tau (..., 98)."""
    out = mlp(params["encoder"], tau)
    return out[..., :ALPHA_DIM], jnp.clip(out[..., ALPHA_DIM:], -12.0, 4.0)


def vae_loss(params: dict, tau: jax.Array, key: jax.Array, beta: float) -> jax.Array:
    """Negative ELBO of Eq. 2 (see module docstring), averaged over the batch tau (B, 98)."""
    mean, log_var = encode(params, tau)
    alpha = mean + jnp.exp(0.5 * log_var) * jax.random.normal(key, mean.shape)
    recon = jnp.sum((decode(params["decoder"], alpha) - tau) ** 2, axis=-1)
    return jnp.mean(recon + beta * gaussian_kl(mean, log_var))


def train_vae(tau: jax.Array, *, key: jax.Array, cfg: VAEConfig = VAEConfig(), log=None) -> dict:
    """Fit the VAE to trajectories tau (N, 98) of the reference robot (full batch, Adam)."""
    k_init, k_train = jax.random.split(key)
    params = init_vae(k_init, cfg)
    opt = optax.adam(cfg.learning_rate)
    state = opt.init(params)
    tau = jnp.asarray(tau, jnp.float32)

    @partial(jax.jit, donate_argnums=(0, 1))
    def step(params, state, k):
        loss, grads = jax.value_and_grad(vae_loss)(params, tau, k, cfg.beta)
        updates, state = opt.update(grads, state)
        return optax.apply_updates(params, updates), state, loss

    for i in range(cfg.steps):
        params, state, loss = step(params, state, jax.random.fold_in(k_train, i))
        if log is not None and (i % 200 == 0 or i == cfg.steps - 1):
            log({"step": i, "loss": float(loss)})
    return params
