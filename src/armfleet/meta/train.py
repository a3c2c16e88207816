"""Meta-training: one jitted step per meta-batch, tasks vmapped, data resident on device.

The step samples ``meta_batch`` training robots, then for each one 5 support and ``query`` query trajectories
among its valid ones, evaluates :func:`armfleet.meta.methods.task_loss` for every task (vmap), averages, and
applies one Adam update. Shapes never change, so the step compiles once. An epoch is
``max(1, n_train // meta_batch)`` steps (the last partial batch is dropped, as the shapes stay fixed).
"""

from __future__ import annotations

import dataclasses
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from armfleet.errors import ConfigError
from armfleet.meta.methods import SHOTS, MethodConfig, Support, init, task_loss


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """The paper's budget (Sec. V-B): Adam 1e-4, 1000 epochs, beta = 5e-3."""

    epochs: int = 1000
    meta_batch: int = 32
    query: int = 50
    learning_rate: float = 1e-4
    beta: float = 5e-3

    def __post_init__(self):
        if self.epochs < 1 or self.meta_batch < 1 or self.query < 1 or self.learning_rate <= 0:
            raise ConfigError(f"invalid meta-training config {self}")


class TaskData(NamedTuple):
    """Every robot's trajectories: alpha (R, N, 6), tau (R, N, 98), valid (R, N) float (1 valid, 0 not)."""

    alpha: jax.Array
    tau: jax.Array
    valid: jax.Array


def sample_tasks(data: TaskData, robot_ids, key, n_query: int):
    """Support (B, 5, ...) and query (B, Q, ...) sets of the robots ``robot_ids`` (B,), among valid pairs."""

    def one(rid, k):
        p = data.valid[rid] / jnp.sum(data.valid[rid])
        idx = jax.random.choice(k, data.valid.shape[1], (SHOTS + n_query,), replace=False, p=p)
        s, q = idx[:SHOTS], idx[SHOTS:]
        return (Support(data.alpha[rid, s], data.tau[rid, s]), Support(data.alpha[rid, q], data.tau[rid, q]),
                data.valid[rid, q])

    return jax.vmap(one)(robot_ids, jax.random.split(key, robot_ids.shape[0]))


def make_step(method: MethodConfig, cfg: TrainConfig, data: TaskData, train_ids: np.ndarray):
    """The jitted meta-training step ``step(params, opt_state, key) -> (params, opt_state, loss)``."""
    opt = optax.adam(cfg.learning_rate)
    ids = jnp.asarray(train_ids)
    n_query = min(cfg.query, int(np.min(np.asarray(data.valid)[train_ids].sum(axis=1))) - SHOTS)
    if n_query < 1:
        raise ConfigError(f"every training robot needs more than {SHOTS} valid trajectories")
    replace = len(train_ids) < cfg.meta_batch

    def loss_fn(params, key):
        k_ids, k_tasks, k_lat = jax.random.split(key, 3)
        rids = jax.random.choice(k_ids, ids, (cfg.meta_batch,), replace=replace)
        support, query, weight = sample_tasks(data, rids, k_tasks, n_query)
        keys = jax.random.split(k_lat, cfg.meta_batch)
        losses = jax.vmap(task_loss, in_axes=(None, 0, 0, 0, 0, None, None))(
            params, support, query, weight, keys, method, cfg.beta)
        return jnp.mean(losses)

    @partial(jax.jit, donate_argnums=(0, 1))
    def step(params, opt_state, key):
        loss, grads = jax.value_and_grad(loss_fn)(params, key)
        updates, opt_state = opt.update(grads, opt_state)
        return optax.apply_updates(params, updates), opt_state, loss

    return opt, step


def meta_train(method: MethodConfig, cfg: TrainConfig, data: TaskData, train_ids, *, key: jax.Array,
               log=None) -> dict:
    """Train ``method`` on the robots ``train_ids``; ``log(metrics)`` once per epoch. Returns the params."""
    train_ids = np.asarray(train_ids)
    data = TaskData(*(jnp.asarray(a, jnp.float32) for a in data))
    k_init, k_run = jax.random.split(key)
    params = init(k_init, method)
    opt, step = make_step(method, cfg, data, train_ids)
    opt_state = opt.init(params)
    steps_per_epoch = max(1, len(train_ids) // cfg.meta_batch)
    i = 0
    for epoch in range(cfg.epochs):
        total = 0.0
        for _ in range(steps_per_epoch):
            params, opt_state, loss = step(params, opt_state, jax.random.fold_in(k_run, i))
            total += loss
            i += 1
        if log is not None:
            log({"epoch": epoch, "loss": float(total) / steps_per_epoch})
    return params
