"""Dense ReLU networks over explicit parameter pytrees: ``init_mlp(key, sizes) -> params``, ``mlp(params, x)``."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from armfleet.shapes import size_class


def normal(key: jax.Array, shape: tuple[int, ...]) -> jax.Array:
    """``jax.random.normal(key, shape)`` (the default float dtype), bit for bit, drawn as a flat vector of the
    next power of two (at least 64) elements and cut to ``shape``. Drawn eagerly, as parameter initialisation is,
    every shape is one more compiled program (about 0.25 s each, 20 or more in a run); this way a size class is
    one. The bits are the same because threefry's element i does not depend on the array's length
    (``jax_threefry_partitionable``, JAX's default; tested)."""
    n = math.prod(shape)
    width = size_class(n, least=64)
    return jax.random.normal(key, (width,))[:n].reshape(shape)


def init_mlp(key: jax.Array, sizes: tuple[int, ...], *, scale: float = 1.0) -> list[dict]:
    """He-initialised layers ``sizes[0] -> ... -> sizes[-1]``: a list of {"w": (in, out), "b": (out,)}."""
    layers = []
    for k, (n_in, n_out) in zip(jax.random.split(key, len(sizes) - 1), zip(sizes[:-1], sizes[1:])):
        w = normal(k, (n_in, n_out)) * jnp.sqrt(2.0 / n_in) * scale
        layers.append({"w": w, "b": jnp.zeros(n_out)})
    return layers


def mlp(params: list[dict], x: jax.Array) -> jax.Array:
    """ReLU between layers, linear output. x (..., in) -> (..., out)."""
    for layer in params[:-1]:
        x = jax.nn.relu(x @ layer["w"] + layer["b"])
    return x @ params[-1]["w"] + params[-1]["b"]


def gaussian_kl(mean: jax.Array, log_var: jax.Array) -> jax.Array:
    """KL(N(mean, exp(log_var)) || N(0, I)) summed over the last axis."""
    return 0.5 * jnp.sum(jnp.exp(log_var) + mean**2 - 1.0 - log_var, axis=-1)
