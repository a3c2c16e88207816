"""The trajectory generative model p(tau | alpha) of the paper (Sec. V-A): dense 6 -> 8 -> 98, ReLU.

Its parameters are one flat vector of 938 numbers (832 weights, 106 biases), the object the meta-learners
generate and adapt: ``phi = [W1 (6x8), b1 (8), W2 (8x98), b2 (98)]``. The output is a normalised 14 x 7
trajectory (see :mod:`armfleet.models.normalize`), time-major: output[14 * 7] = step 0 joints 0..6, step 1, ...
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from armfleet.models.mlp import normal

ALPHA_DIM = 6
HIDDEN = 8
STEPS, JOINTS = 14, 7
OUT = STEPS * JOINTS
N_PARAMS = ALPHA_DIM * HIDDEN + HIDDEN + HIDDEN * OUT + OUT  # 938


def unflatten(phi: jax.Array, in_dim: int = ALPHA_DIM):
    """Split a flat parameter vector (in_dim*8 + 8 + 8*98 + 98,) into (W1, b1, W2, b2).

    Plain slices on purpose: ``jax.flatten_util.ravel_pytree``'s inverse gives the same arrays, but its backward
    pass is other operations, and the float32 VAE trained with it differed in the last bits (measured), which would
    move every published number without a change in the maths."""
    i = 0
    parts = []
    for shape in ((in_dim, HIDDEN), (HIDDEN,), (HIDDEN, OUT), (OUT,)):
        size = 1
        for s in shape:
            size *= s
        parts.append(phi[i:i + size].reshape(shape))
        i += size
    return parts


def n_params(in_dim: int = ALPHA_DIM) -> int:
    return in_dim * HIDDEN + HIDDEN + HIDDEN * OUT + OUT


def decode(phi: jax.Array, alpha: jax.Array) -> jax.Array:
    """Normalised trajectories (..., 98) for action latents alpha (..., in_dim) under parameters phi (938,)."""
    w1, b1, w2, b2 = unflatten(phi, alpha.shape[-1])
    return jax.nn.relu(alpha @ w1 + b1) @ w2 + b2


def init_decoder(key: jax.Array, in_dim: int = ALPHA_DIM) -> jax.Array:
    """A He-initialised flat parameter vector."""
    k1, k2 = jax.random.split(key)
    w1 = normal(k1, (in_dim, HIDDEN)) * jnp.sqrt(2.0 / in_dim)
    w2 = normal(k2, (HIDDEN, OUT)) * jnp.sqrt(2.0 / HIDDEN) * 0.5
    return jnp.concatenate([w1.ravel(), jnp.zeros(HIDDEN), w2.ravel(), jnp.zeros(OUT)])


def trajectory_loss(phi: jax.Array, alpha: jax.Array, tau: jax.Array, weight: jax.Array | None = None) -> jax.Array:
    """L(phi, D) = mean_k w_k ||decode(phi, alpha_k) - tau_k||^2 / 98: the negative Gaussian log-likelihood
    -log p_phi(tau | alpha) of Eq. 2 and Eq. 4 up to a constant (unit variance per normalised joint value).
    alpha (K, d), tau (K, 98), weight (K,) optional (0 for padding)."""
    err = jnp.mean((decode(phi, alpha) - tau) ** 2, axis=-1)
    if weight is None:
        return jnp.mean(err)
    return jnp.sum(err * weight) / jnp.maximum(jnp.sum(weight), 1.0)


assert N_PARAMS == 938
