"""The two reference points of every table: no adaptation, and an oracle decoder per test robot.

* no_adapt: the reference robot's VAE decoder used as is on the new robot.
* oracle: a 938-parameter decoder fitted to the full dataset of the test robot, min_phi L(phi, D_test) (the
  loss of Eq. 2's likelihood term), trained to convergence: Adam on a cosine schedule, early stopping on a
  held-out part of the robot's own trajectories (the parameters with the lowest held-out loss are kept). With
  ``end`` (the robot's kinematics and end positions) the loss has the task-space term of
  :func:`armfleet.meta.methods.end_loss` as well: the best decoder of this size for reaching, the bound the
  meta-learners are measured against.
"""

from __future__ import annotations

import dataclasses
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import optax

from armfleet.errors import ConfigError
from armfleet.meta.methods import EndTarget, end_loss
from armfleet.models.decoder import decode, init_decoder


@dataclasses.dataclass(frozen=True)
class OracleConfig:
    """steps: Adam steps (cosine decay from ``learning_rate`` to 1% of it); ``holdout``: share of the robot's
    valid trajectories kept out of the fit for early stopping, checked every ``check_every`` steps;
    ``end_weight``: weight of the task-space term (0: the trajectory loss alone)."""

    steps: int = 20000
    learning_rate: float = 3e-3
    holdout: float = 0.2
    check_every: int = 500
    end_weight: float = 1.0

    def __post_init__(self):
        if isinstance(self.steps, bool) or not isinstance(self.steps, int) or self.steps < 1:
            raise ConfigError(f"oracle steps {self.steps} must be a whole number >= 1")
        if not 0 < self.learning_rate < 1:
            raise ConfigError(f"oracle learning_rate {self.learning_rate} must be in (0, 1)")
        if not 0 <= self.holdout < 1:
            raise ConfigError(f"oracle holdout {self.holdout} must be in [0, 1)")
        if not 0 <= self.end_weight < float("inf"):
            raise ConfigError(f"oracle end_weight {self.end_weight} must be a finite number >= 0")


def _loss(phi, alpha, tau, weight, end, end_weight):
    pred = decode(phi, alpha)
    err = jnp.mean((pred - tau) ** 2, axis=-1)
    loss = jnp.sum(err * weight) / jnp.maximum(jnp.sum(weight), 1.0)
    if end is not None:
        loss = loss + end_weight * end_loss(pred, weight, end)
    return loss


def train_oracle(alpha, tau, weight, *, key: jax.Array, cfg: OracleConfig = OracleConfig(),
                 end: EndTarget | None = None) -> jax.Array:
    """A decoder (938,) fitted to one robot's trajectories: alpha (N, 6), tau (N, 98), weight (N,) validity;
    ``end``: its kinematics and the trajectories' end positions ``ends`` (N, 3) for the task-space term."""
    alpha, tau, weight = (jnp.asarray(a, jnp.float32) for a in (alpha, tau, weight))
    k_init, k_split = jax.random.split(key)
    valid = np.flatnonzero(np.asarray(weight) > 0)
    n_hold = int(round(cfg.holdout * valid.size)) if valid.size >= 10 else 0
    held = np.asarray(jax.random.permutation(k_split, valid))[:n_hold]
    fit_w = np.asarray(weight).copy()
    fit_w[held] = 0.0
    hold_w = np.zeros_like(fit_w)
    hold_w[held] = 1.0
    fit_w, hold_w = jnp.asarray(fit_w), jnp.asarray(hold_w)
    if end is not None:
        end = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float32), end)
    return _fit(init_decoder(k_init), alpha, tau, fit_w, hold_w if n_hold else fit_w, end, cfg=cfg)


@partial(jax.jit, static_argnames="cfg")
def _fit(phi, alpha, tau, fit_w, check_w, end, *, cfg: OracleConfig):
    """Adam on :func:`_loss` with ``fit_w`` from ``phi`` for ``cfg.steps`` steps (cosine decay); returns the
    decoder of the lowest loss with ``check_w`` among those after every ``cfg.check_every`` steps. The robot's
    data are arguments, so every robot of one shape shares one compilation."""
    opt = optax.adam(optax.cosine_decay_schedule(cfg.learning_rate, cfg.steps, alpha=0.01))
    checks = max(1, cfg.steps // cfg.check_every)
    per_check = cfg.steps // checks

    def step(carry, _):
        phi, state = carry
        grads = jax.grad(_loss)(phi, alpha, tau, fit_w, end, cfg.end_weight)
        updates, state = opt.update(grads, state, phi)
        return (optax.apply_updates(phi, updates), state), None

    def check(carry, _):
        phi, state, best, best_loss = carry
        (phi, state), _ = jax.lax.scan(step, (phi, state), None, length=per_check)
        loss = _loss(phi, alpha, tau, check_w, end, cfg.end_weight)
        better = loss < best_loss
        return (phi, state, jnp.where(better, phi, best), jnp.where(better, loss, best_loss)), None

    carry = (phi, opt.init(phi), phi, jnp.asarray(jnp.inf))
    return jax.lax.scan(check, carry, None, length=checks)[0][2]


def best_sample(states, support_losses):
    """The adapted state with the lowest support loss (the option named in Sec. IV-B)."""
    return jax.tree_util.tree_map(lambda s: s[jnp.argmin(support_losses)], states)
