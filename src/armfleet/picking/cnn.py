"""The visuomotor sub-policy pi(alpha | image) of Sec. V-D: the paper's CNN, trained supervised then by EM.

Architecture (the paper's): four 5 x 5 convolutions with [64, 32, 32, 1] channels (ReLU, the last one linear: a
1-channel ReLU map starts 90% dead, measured), then dense
[1058 -> 16 -> 16 -> 6]. The paper does not give strides or padding; here SAME padding with stride 2 in the first
two convolutions on a 92 x 184 RGB image, so the fourth convolution's map is 23 x 46 x 1 = 1058 values, the
paper's dense input (the other option, VALID padding without strides on a 39 x 62 image, would see the 0.3 m
wide picking area at 5 mm per pixel, too coarse to place a 5 cm gripper). The policy is Gaussian: the CNN gives
the mean, a learned state-independent log standard deviation (relative to the training latents' spread) the
spread: EM's search distribution.

The policy sees only the image: not the robot, not the gripper it drives.
"""

from __future__ import annotations

import dataclasses
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import optax

from armfleet.errors import ConfigError
from armfleet.models.decoder import ALPHA_DIM
from armfleet.models.mlp import normal

CHANNELS = (64, 32, 32, 1)
STRIDES = (2, 2, 1, 1)
KERNEL = 5
DENSE = (1058, 16, 16, ALPHA_DIM)


@dataclasses.dataclass(frozen=True)
class CNNConfig:
    """Supervised training of the CNN (Adam with a short warm-up and cosine decay to 1%, minibatches) on the
    reference robot's latents."""

    epochs: int = 40
    batch: int = 64
    learning_rate: float = 1e-3
    #: start of EM's search spread, log std
    start_log_std: float = -2.0

    def __post_init__(self):
        if self.epochs < 1 or self.batch < 1 or not 0 < self.learning_rate < 1:
            raise ConfigError(f"invalid CNN config {self}")


def init_cnn(key: jax.Array) -> dict:
    """He-initialised parameters: convs [{w (5, 5, in, out), b}], dense [{w, b}], log_std (6,), and the fixed
    output scaling out_mean, out_std (6,) (the training latents' mean and spread, never trained)."""
    keys = jax.random.split(key, len(CHANNELS) + len(DENSE))
    convs, c_in = [], 3
    for k, c in zip(keys, CHANNELS):
        w = normal(k, (KERNEL, KERNEL, c_in, c)) * np.sqrt(2.0 / (KERNEL * KERNEL * c_in))
        convs.append({"w": w, "b": jnp.zeros(c)})
        c_in = c
    dense = []
    for k, (a, b) in zip(keys[len(CHANNELS):], zip(DENSE[:-1], DENSE[1:])):
        dense.append({"w": normal(k, (a, b)) * np.sqrt(2.0 / a), "b": jnp.zeros(b)})
    dense[-1]["w"] = dense[-1]["w"] * 0.1
    return {"convs": convs, "dense": dense, "log_std": jnp.full(ALPHA_DIM, -2.0, jnp.float32),
            "out_mean": jnp.zeros(ALPHA_DIM), "out_std": jnp.ones(ALPHA_DIM)}


def preprocess(images) -> jax.Array:
    """uint8 images (..., 92, 184, 3) -> float32 in [-0.5, 0.5]."""
    return jnp.asarray(images, jnp.float32) / 255.0 - 0.5


def cnn_mean(params: dict, x: jax.Array) -> jax.Array:
    """The policy mean alpha (B, 6) for preprocessed images x (B, 92, 184, 3)."""
    for i, (layer, stride) in enumerate(zip(params["convs"], STRIDES)):
        x = jax.lax.conv_general_dilated(x, layer["w"], (stride, stride), "SAME",
                                         dimension_numbers=("NHWC", "HWIO", "NHWC")) + layer["b"]
        x = jax.nn.relu(x) if i < len(STRIDES) - 1 else x
    x = x.reshape(x.shape[0], -1)
    assert x.shape[1] == DENSE[0], x.shape
    for i, layer in enumerate(params["dense"]):
        x = x @ layer["w"] + layer["b"]
        if i < len(params["dense"]) - 1:
            x = jax.nn.relu(x)
    # the head is trained on standardised latents (the VAE's latents have offsets and spreads of several units)
    return jax.lax.stop_gradient(params["out_mean"]) + jax.lax.stop_gradient(params["out_std"]) * x


@jax.jit
def _mean_jit(params, images):
    return cnn_mean(params, preprocess(images))


def predict_latents(params: dict, images, *, batch: int = 256) -> np.ndarray:
    """The policy mean (N, 6) for uint8 images (N, 92, 184, 3), in batches of ``batch``."""
    images = np.asarray(images)
    out = []
    for s in range(0, len(images), batch):
        chunk = images[s:s + batch]
        pad = batch - len(chunk)
        if pad:  # one program shape
            chunk = np.concatenate([chunk, np.repeat(chunk[:1], pad, axis=0)])
        out.append(np.asarray(_mean_jit(params, chunk))[:batch - pad])
    return np.concatenate(out) if out else np.zeros((0, ALPHA_DIM), np.float32)


def log_prob(params: dict, x: jax.Array, alpha: jax.Array) -> jax.Array:
    """log pi(alpha | image) (K, B) of samples alpha (K, B, 6) for preprocessed images x (B, ...)."""
    mean = cnn_mean(params, x)
    log_std = params["log_std"] + jnp.log(jax.lax.stop_gradient(params["out_std"]))
    z = (alpha - mean) / jnp.exp(log_std)
    return jnp.sum(-0.5 * z**2 - log_std - 0.5 * jnp.log(2 * jnp.pi), axis=-1)


def train_supervised(images, alphas, *, key: jax.Array, cfg: CNNConfig = CNNConfig(), log=None) -> dict:
    """Regress the CNN mean on the reference latents: images (N, 92, 184, 3) uint8 -> alphas (N, 6), mean squared
    error, shuffled minibatches (the last partial batch of an epoch dropped: one program shape)."""
    images = np.asarray(images)
    alphas = jnp.asarray(alphas, jnp.float32)
    n = len(images)
    if n < cfg.batch:
        raise ConfigError(f"the CNN needs at least {cfg.batch} training images, got {n}")
    k_init, k_perm = jax.random.split(key)
    params = init_cnn(k_init)
    params["out_mean"], params["out_std"] = jnp.mean(alphas, axis=0), jnp.std(alphas, axis=0) + 1e-6
    per_epoch = n // cfg.batch
    total = cfg.epochs * per_epoch
    opt = optax.adam(optax.warmup_cosine_decay_schedule(0.0, cfg.learning_rate, min(200, total // 10 + 1),
                                                        max(total, 2), end_value=0.01 * cfg.learning_rate))
    state = opt.init(params)

    @partial(jax.jit, donate_argnums=(0, 1))
    def step(params, state, x, y):
        loss, grads = jax.value_and_grad(
            lambda p: jnp.mean(((cnn_mean(p, preprocess(x)) - y) / p["out_std"]) ** 2))(params)
        updates, state = opt.update(grads, state)
        return optax.apply_updates(params, updates), state, loss

    for epoch in range(cfg.epochs):
        perm = np.asarray(jax.random.permutation(jax.random.fold_in(k_perm, epoch), n))
        total = 0.0
        for b in range(per_epoch):
            idx = perm[b * cfg.batch:(b + 1) * cfg.batch]
            params, state, loss = step(params, state, images[idx], alphas[idx])
            total += float(loss)
        if log is not None:
            log({"epoch": epoch, "loss": total / per_epoch})
    # float32, not weakly typed (as init_cnn's): EM's jitted step then compiles once, not three times
    params["log_std"] = jnp.full(ALPHA_DIM, cfg.start_log_std, jnp.float32)
    return params
