"""The sub-policy pi_theta(alpha | goal): a Gaussian over the 6-D action latent (Sec. III, IV-D, V-A).

Mean: dense goal -> 16 -> 16 -> 6 (ReLU); a learned, state-independent log standard deviation (6,). The goal
encoder is the first stage (:func:`armfleet.rollout.features`): for reaching, the goal position normalised by the
workspace box; the visuomotor task swaps in an image CNN with the same output contract.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from armfleet.models.decoder import ALPHA_DIM
from armfleet.models.mlp import init_mlp, mlp
from armfleet.rollout import box_features


def init_policy(key: jax.Array, goal_dim: int = 3, hidden: tuple[int, ...] = (16, 16)) -> dict:
    # log_std float32, not weakly typed: a weak start made EM's jitted iteration compile three times (the first
    # update returns it strongly typed, then Adam's moments follow), the same program each time
    return {"mean": init_mlp(key, (goal_dim, *hidden, ALPHA_DIM)), "log_std": jnp.full(ALPHA_DIM, -0.5, jnp.float32)}


def policy_mean(params: dict, feats: jax.Array) -> jax.Array:
    return mlp(params["mean"], feats)


def goal_latents(params: dict, goals, box) -> np.ndarray:
    """The action latents alpha = mean of pi(alpha | goal) (..., 6) for goal positions (..., 3) in metres,
    ``box`` = (center (3,), half_extents (3,)) of the workspace: the first stage of every rollout."""
    return np.asarray(policy_mean(params, box_features(goals, box)))


def log_prob(params: dict, feats: jax.Array, alpha: jax.Array) -> jax.Array:
    """log pi(alpha | goal) of the diagonal Gaussian, summed over the 6 dims."""
    mean, log_std = policy_mean(params, feats), params["log_std"]
    z = (alpha - mean) / jnp.exp(log_std)
    return jnp.sum(-0.5 * z**2 - log_std - 0.5 * jnp.log(2 * jnp.pi), axis=-1)


def sample(params: dict, feats: jax.Array, key: jax.Array, n: int) -> jax.Array:
    """n samples per goal: (n, ..., 6)."""
    mean = policy_mean(params, feats)
    return mean + jnp.exp(params["log_std"]) * jax.random.normal(key, (n,) + mean.shape)
