"""Meta-training: one jitted step per meta-batch, tasks vmapped, data resident on device.

The step samples ``meta_batch`` training robots, then for each one 5 support and ``query`` query trajectories
among its valid ones, evaluates :func:`armfleet.meta.methods.task_loss` for every task (vmap), averages, and
applies one Adam update. Shapes never change, so the step compiles once; the training robots' ids are padded to
the fleet's size (:func:`step_ids`) and the step's static config leaves out the training's length
(:func:`step_config`), so the trainings of every scenario share one program per method and number of runs, where
a constant rate and uniform draws let them (measured: the quick preset 146 -> 113 s, the same bits). An epoch is
``max(1, n_train // meta_batch)`` steps (the last partial batch is dropped, as the shapes stay fixed).
"""

from __future__ import annotations

import dataclasses
import json
from functools import partial
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from armfleet.checkpoint import load_checkpoint, read_config, save_checkpoint
from armfleet.errors import ConfigError
from armfleet.meta.methods import REGISTRY, SHOTS, EndTarget, MethodConfig, Support, init, task_loss


#: learning-rate schedules of TrainConfig.schedule
SCHEDULES = ("constant", "cosine", "tail")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """The paper's budget (Sec. V-B): Adam 1e-4, 1000 epochs, beta = 5e-3; beyond the paper, the task-space term
    of the outer loss with weight 1 (``end_weight``; 0 is the paper's Eq. 4 alone): over 3 training seeds in
    scenario (b) it took ours from 2.54 to 1.23 cm (results/paper, the ablation section)."""

    epochs: int = 1000
    meta_batch: int = 32
    query: int = 50
    learning_rate: float = 1e-4
    beta: float = 5e-3
    #: weight of the task-space term of the outer loss (beyond the paper; 0: the paper's Eq. 4 alone), see
    #: :func:`armfleet.meta.methods.end_loss`
    end_weight: float = 1.0
    #: draw the meta-batch's robots so that every platform (TaskData.group) is drawn equally often, whatever
    #: its number of training robots (beyond the paper, which draws robots uniformly; matters in (d))
    balance_platforms: bool = False
    #: the learning rate over the training: "constant" (the paper's Adam), "cosine" (a short linear warm-up
    #: to ``learning_rate``, then cosine decay to 1% of it at the last step) or "tail" (constant, then a linear
    #: decay to 1% of it over the last 10% of the steps)
    schedule: str = "constant"
    #: at most this many steps (None: epochs x steps per epoch, the paper's rule): a fixed budget per training
    #: whatever the number of training robots, see :func:`epochs_for`
    max_steps: int | None = None
    #: at least this many steps (None: epochs x steps per epoch, the paper's rule): a training on few robots,
    #: whose epochs are few steps, gets more epochs; ``max_steps`` wins where both bind, see :func:`epochs_for`
    min_steps: int | None = None
    #: start every run's decoder(s) with its hidden biases -mean(alpha) W1, the mean over its training robots'
    #: valid pairs (:func:`armfleet.meta.methods.centred_decoder`; beyond the paper): He-initialised biases are 0,
    #: each unit's boundary then passes through the origin, and the latents sit off it (component means up to 5.8
    #: in the quick preset, 2.8 in the paper preset), so most units start active on few goals; measured (the
    #: README's reaching section): in the quick preset's (b) 3 of 8 training seeds of ours stalled without it,
    #: none with it. False: the first releases' initialisation (the picking experiment's, not measured there)
    centred_init: bool = True

    def __post_init__(self):
        for name in ("epochs", "meta_batch", "query"):
            if isinstance(getattr(self, name), bool) or not isinstance(getattr(self, name), int) or getattr(
                    self, name) < 1:
                raise ConfigError(f"meta-training {name} must be a whole number >= 1, got {getattr(self, name)}")
        if not 0 < self.learning_rate < 1:
            raise ConfigError(f"--learning-rate {self.learning_rate} must be a number in (0, 1), e.g. 1e-3")
        if not 0 <= self.beta < float("inf"):
            raise ConfigError(f"beta {self.beta} must be a finite number >= 0")
        if not 0 <= self.end_weight < float("inf"):
            raise ConfigError(f"end_weight {self.end_weight} must be a finite number >= 0")
        if not isinstance(self.centred_init, bool):
            raise ConfigError(f"centred_init {self.centred_init!r} must be True or False")
        if self.schedule not in SCHEDULES:
            raise ConfigError(f"unknown learning-rate schedule {self.schedule!r}: choose {', '.join(SCHEDULES)}")
        for name in ("max_steps", "min_steps"):
            n = getattr(self, name)
            if n is not None and (isinstance(n, bool) or not isinstance(n, int) or n < 1):
                raise ConfigError(f"{name} {n} must be a whole number >= 1 (or None)")


def optimizer(cfg: TrainConfig, n_train: int) -> optax.GradientTransformation:
    """Adam with ``cfg``'s learning rate and schedule for a training on ``n_train`` robots."""
    return _optimizer(cfg, schedule_steps(cfg, n_train))


def schedule_steps(cfg: TrainConfig, n_train: int) -> int | None:
    """The step count a training on ``n_train`` robots gives ``cfg``'s learning-rate schedule; None for the
    constant rate, which needs none (so trainings on different numbers of robots share one step program)."""
    if cfg.schedule == "constant":
        return None
    return epochs_for(cfg, n_train) * max(1, n_train // cfg.meta_batch)


def _optimizer(cfg: TrainConfig, total: int | None) -> optax.GradientTransformation:
    """Adam with ``cfg``'s learning rate and schedule over ``total`` steps (:func:`schedule_steps`)."""
    if cfg.schedule == "constant":
        return optax.adam(cfg.learning_rate)
    if cfg.schedule == "tail":
        tail = max(1, total // 10)
        return optax.adam(optax.join_schedules(
            [optax.constant_schedule(cfg.learning_rate),
             optax.linear_schedule(cfg.learning_rate, 0.01 * cfg.learning_rate, tail)], [total - tail]))
    warmup = max(1, min(200, total // 10))
    return optax.adam(optax.warmup_cosine_decay_schedule(0.0, cfg.learning_rate, warmup, max(total, warmup + 1),
                                                         end_value=0.01 * cfg.learning_rate))


def epochs_for(cfg: TrainConfig, n_train: int) -> int:
    """Epochs of a training on ``n_train`` robots: ``cfg.epochs``; more where that is fewer than
    ``cfg.min_steps`` steps (rounded up to whole epochs); fewer where it would exceed ``cfg.max_steps`` (to the
    nearest whole epoch, at least one). An epoch is max(1, n_train // meta_batch) steps."""
    per_epoch = max(1, n_train // cfg.meta_batch)
    epochs = cfg.epochs
    if cfg.min_steps is not None:
        epochs = max(epochs, -(-cfg.min_steps // per_epoch))
    if cfg.max_steps is None:
        return epochs
    return max(1, min(epochs, round(cfg.max_steps / per_epoch)))


class TaskData(NamedTuple):
    """Every robot's trajectories: alpha (R, N, 6), tau (R, N, 98), valid (R, N) float (1 valid, 0 not);
    optionally what the task-space term of the outer loss needs (``TrainConfig.end_weight`` > 0): ``kin`` the
    robots' kinematics (KinParams stacked on R), ``home``/``half`` (R, 7) their normalisation
    (:mod:`armfleet.models.normalize`), ``ends`` (R, N, 3) the trajectories' end positions (m); ``group`` (R,)
    each robot's platform index (``TrainConfig.balance_platforms``)."""

    alpha: jax.Array
    tau: jax.Array
    valid: jax.Array
    kin: object = None
    home: jax.Array | None = None
    half: jax.Array | None = None
    ends: jax.Array | None = None
    group: jax.Array | None = None


def sample_tasks(data: TaskData, robot_ids, key, n_query: int):
    """Support (B, 5, ...) and query (B, Q, ...) sets of the robots ``robot_ids`` (B,), among valid pairs."""

    def one(rid, k):
        p = data.valid[rid] / jnp.sum(data.valid[rid])
        idx = jax.random.choice(k, data.valid.shape[1], (SHOTS + n_query,), replace=False, p=p)
        s, q = idx[:SHOTS], idx[SHOTS:]
        robot = None
        if data.kin is not None:
            robot = EndTarget(jax.tree_util.tree_map(lambda a: a[rid], data.kin), data.home[rid], data.half[rid],
                              data.ends[rid, q])
        return (Support(data.alpha[rid, s], data.tau[rid, s]), Support(data.alpha[rid, q], data.tau[rid, q]),
                data.valid[rid, q], robot)

    return jax.vmap(one)(robot_ids, jax.random.split(key, robot_ids.shape[0]))


def query_size(cfg: TrainConfig, data: TaskData) -> int:
    """Query-set size: ``cfg.query``, or fewer where some robot has fewer valid trajectories."""
    n_query = min(cfg.query, int(np.min(np.asarray(data.valid).sum(axis=1))) - SHOTS)
    if n_query < 1:
        raise ConfigError(f"every robot needs more than {SHOTS} valid trajectories to meta-train on")
    return n_query


def platform_weights(group: jax.Array) -> jax.Array:
    """Draw probabilities (n,) of n training robots of platforms ``group`` (n,) that give every platform the
    same share: 1 / (number of platforms x robots of the robot's platform)."""
    p = 1.0 / jnp.sum(group[:, None] == group[None, :], axis=1)
    return p / jnp.sum(p)


class Draw(NamedTuple):
    """How a step draws its meta-batch's robots from ids padded to a common width (:func:`padded_ids`):
    ``replace`` (fewer robots than the meta-batch) and ``rounds``, the sort rounds ``jax.random.permutation``
    takes for that many robots. Static: every training with the same Draw shares one step program, whatever
    its number of robots."""

    replace: bool
    rounds: int


def draw_of(n_train: int, meta_batch: int) -> Draw:
    """The :class:`Draw` of a training on ``n_train`` robots (the rounds: jax.random's own rule, 3 log n /
    log(2^32 - 1) rounded up; 1 below 1626 robots)."""
    rounds = int(np.ceil(3 * np.log(max(1, n_train)) / np.log(np.iinfo(np.uint32).max)))
    return Draw(replace=n_train < meta_batch, rounds=rounds)


def padded_ids(train_ids, width: int) -> tuple[np.ndarray, np.ndarray]:
    """ids (S, n) -> (ids (S, width) padded with their first id, counts (S,) = n): the form the step takes, so
    that trainings on different numbers of robots (the scenarios) share one compiled program."""
    train_ids = np.asarray(train_ids)
    s, n = train_ids.shape
    if n > width:
        raise ConfigError(f"{n} training robots do not fit a padding width of {width}")
    pad = np.repeat(train_ids[:, :1], width - n, axis=1)
    return np.concatenate([train_ids, pad], axis=1).astype(np.int32), np.full(s, n, np.int32)


def draw_robots(key, ids, count, size: int, draw: Draw):
    """``jax.random.choice(key, ids[:count], (size,), replace=draw.replace)``, bit for bit, for ids (N,) padded
    past ``count`` (traced): with replacement ``randint`` below ``count``; without, jax's sort-based permutation
    (``draw.rounds`` stable sorts by fresh random 32-bit keys) with the padding's keys at their maximum, so that
    the padding sorts last and the first ``count`` keys are the unpadded draw's (the threefry bits of element i
    do not depend on the array's length: ``jax_threefry_partitionable``, tested)."""
    if draw.replace:
        return ids[jax.random.randint(key, (size,), 0, count)]
    real = jnp.arange(ids.shape[0]) < count
    x = ids
    for _ in range(draw.rounds):
        key, sub = jax.random.split(key)
        bits = jnp.where(real, jax.random.bits(sub, ids.shape, jnp.uint32), jnp.uint32(np.iinfo(np.uint32).max))
        _, x = jax.lax.sort_key_val(bits, x)
    return x[:size]


def _loss(params, key, data: TaskData, ids, count, draw: Draw | None, method: MethodConfig, cfg: TrainConfig,
          n_query: int, calibrating: bool = False):
    """The mean task loss of one meta-batch. ids: the training robots, (n,) with ``draw`` None (the meta-batch
    drawn by ``jax.random.choice``), or (N,) padded past ``count`` with ``draw`` (:func:`draw_robots`)."""
    k_ids, k_tasks, k_lat = jax.random.split(key, 3)
    if cfg.balance_platforms:
        if data.group is None:
            raise ConfigError("balance_platforms needs the robots' platforms in the task data (TaskData.group)")
        if draw is not None:
            raise ConfigError("platform-balanced draws take unpadded training ids")
        rids = jax.random.choice(k_ids, ids, (cfg.meta_batch,), replace=ids.shape[0] < cfg.meta_batch,
                                 p=platform_weights(data.group[ids]))
    elif draw is None:
        rids = jax.random.choice(k_ids, ids, (cfg.meta_batch,), replace=ids.shape[0] < cfg.meta_batch)
    else:
        rids = draw_robots(k_ids, ids, count, cfg.meta_batch, draw)
    support, query, weight, ends = sample_tasks(data, rids, k_tasks, n_query)
    keys = jax.random.split(k_lat, cfg.meta_batch)
    if cfg.end_weight > 0:
        if ends is None:
            raise ConfigError("end_weight > 0 needs the robots' kinematics in the task data (task_data(..., "
                              "kinematics=True))")
        losses = jax.vmap(task_loss, in_axes=(None, 0, 0, 0, 0, None, None, 0, None, None))(
            params, support, query, weight, keys, method, cfg.beta, ends, cfg.end_weight, calibrating)
    else:
        losses = jax.vmap(task_loss, in_axes=(None, 0, 0, 0, 0, None, None, None, None, None))(
            params, support, query, weight, keys, method, cfg.beta, None, 0.0, calibrating)
    return jnp.mean(losses)


def step_config(cfg: TrainConfig) -> TrainConfig:
    """``cfg`` with the fields that only set the number of steps (epochs, max_steps, min_steps) at fixed values:
    the static config of the step program, so that trainings of other lengths share its compilation (the
    schedule's step count is :func:`schedule_steps`, a static argument of its own)."""
    return dataclasses.replace(cfg, epochs=1, max_steps=None, min_steps=None)


def step_ids(cfg: TrainConfig, data: TaskData, train_ids):
    """(ids, counts, draw) the step takes for ``train_ids`` (S, n): padded to the number of robots in ``data``
    with their :class:`Draw` (:func:`padded_ids`); unpadded, with draw None, where the meta-batch is drawn by
    platform (``cfg.balance_platforms``: that draw is left as ``jax.random.choice`` makes it)."""
    train_ids = np.asarray(train_ids)
    if cfg.balance_platforms:
        return jnp.asarray(train_ids), jnp.full(train_ids.shape[0], train_ids.shape[1], jnp.int32), None
    ids, counts = padded_ids(train_ids, data.alpha.shape[0])
    return jnp.asarray(ids), jnp.asarray(counts), draw_of(train_ids.shape[1], cfg.meta_batch)


#: the most meta-training steps one call of :func:`train_step_runs` runs (a loop inside the program: one dispatch
#: per chunk, not per step; measured, the same bits as one call per step)
STEP_CHUNK = 32


@partial(jax.jit, static_argnames=("method", "cfg", "n_query", "total", "draw"), donate_argnums=(0, 1))
def train_step_runs(params, opt_state, keys, start, n, data: TaskData, ids, counts, *, method: MethodConfig,
                    cfg: TrainConfig, n_query: int, total: int | None, draw: Draw | None):
    """Meta-training steps ``start`` .. ``start + n - 1`` of S independent runs (vmapped), n <= STEP_CHUNK
    (traced: one program for every n): params, opt_state, the runs' keys (S,), ids (S, N) and counts (S,)
    (:func:`step_ids`) -> (params, opt_state, losses (STEP_CHUNK, S), of which the first n rows are the steps').
    Step i's key is ``fold_in(key, i)``, inside the program (the same bits as folding outside). ``total``: the
    schedule's steps (:func:`schedule_steps`). data, ids and counts are arguments, not constants, so every
    training of the same method, step config (:func:`step_config`), schedule and draw shares one compilation."""

    def one(p, s, k, i, c):
        loss, grads = jax.value_and_grad(_loss)(p, k, data, i, c, draw, method, cfg, n_query)
        updates, s = _optimizer(cfg, total).update(grads, s, p)
        return optax.apply_updates(p, updates), s, loss

    def body(j, carry):
        params, opt_state, losses = carry
        ks = jax.vmap(lambda k: jax.random.fold_in(k, start + j.astype(jnp.uint32)))(keys)
        if ks.shape[0] == 1:  # one run: skip the vmap, whose batching of the sampling costs about 25% here
            squeeze = lambda tree: jax.tree_util.tree_map(lambda a: a[0], tree)  # noqa: E731
            out = one(squeeze(params), squeeze(opt_state), ks[0], ids[0], counts[0])
            params, opt_state, loss = jax.tree_util.tree_map(lambda a: a[None], out)
        else:
            params, opt_state, loss = jax.vmap(one)(params, opt_state, ks, ids, counts)
        return params, opt_state, losses.at[j].set(loss)

    losses = jnp.zeros((STEP_CHUNK, keys.shape[0]), jnp.float32)
    return jax.lax.fori_loop(0, n, body, (params, opt_state, losses))


def run_params(params: dict, s) -> dict:
    """Run ``s`` (an index, or an index array) of ``params`` with a leading run axis, sliced on the host and put
    on the device as it is: the same arrays, where indexing the device arrays compiled a slicing program per
    parameter shape (32 in a grid worker of the quick preset)."""
    return jax.tree_util.tree_map(lambda a: jax.device_put(np.asarray(a)[s]), params)


def init_runs(keys: jax.Array, method: MethodConfig, centre: np.ndarray | None = None) -> dict:
    """The initial meta-parameters of S runs (keys (S,)), stacked on a leading axis: the vmapped ``init``'s bits
    (tested). Drawn eagerly, as a jitted init draws other bits, and run by run, so that its many small programs
    do not depend on S (vmapped, every number of runs compiled them again). Stacked on the host and put on the
    device as it is (``jnp.asarray`` would compile a program per shape to stage it). ``centre`` (S, 6): each
    run's decoders start centred on that mean input (``Method.centre``, :attr:`TrainConfig.centred_init`)."""
    runs = [init(k, method) for k in keys]
    params = jax.tree_util.tree_map(lambda *leaves: np.stack(leaves), *runs)
    if centre is not None:
        params = REGISTRY[method.method].centre(params, centre)
    return jax.tree_util.tree_map(jax.device_put, params)


def mean_inputs(data: TaskData, train_ids) -> np.ndarray:
    """Each run's mean decoder input (S, 6): alpha over the valid pairs of its training robots (rows of
    ``train_ids`` (S, n_train)), in float64; 0 for a run without one (its decoders then start as He's)."""
    alpha, valid = np.asarray(data.alpha, np.float64), np.asarray(data.valid, np.float64)
    ids = np.asarray(train_ids)
    w = valid[ids]  # (S, n_train, N)
    return np.einsum("srn,srni->si", w, alpha[ids]) / np.maximum(w.sum(axis=(1, 2)), 1.0)[:, None]


@partial(jax.jit, static_argnames=("cfg", "total"))
def _init_states(params, *, cfg: TrainConfig, total: int | None):
    """The optimiser states of S runs (params with a leading axis S) in one program: zeros, as the eager
    ``vmap`` gives them, where that was one compiled program per parameter shape (31 in a grid worker of the
    quick preset, about 1.4 s)."""
    return jax.vmap(_optimizer(cfg, total).init)(params)


def make_step(method: MethodConfig, cfg: TrainConfig, data: TaskData, train_ids, *, keys: jax.Array):
    """The training state of S runs (rows of ``train_ids`` (S, n_train), keys (S,)) and its bound step
    ``step(state, i, n=None) -> (state, losses)``: step i alone (losses (S,)), or with ``n`` (1 <= n <=
    STEP_CHUNK) steps i .. i + n - 1 in one call (losses (n, S)): exactly what :func:`meta_train_runs` executes."""
    centre = mean_inputs(data, train_ids) if cfg.centred_init else None
    data = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float32), data)
    n_query = query_size(cfg, data)
    n_train = np.asarray(train_ids).shape[-1]
    k_init = jax.vmap(lambda k: jax.random.split(k)[0])(keys)
    k_run = jax.vmap(lambda k: jax.random.split(k)[1])(keys)
    ids, counts, draw = step_ids(cfg, data, train_ids)
    static = {"method": method, "cfg": step_config(cfg), "n_query": n_query, "total": schedule_steps(cfg, n_train),
              "draw": draw}
    params = init_runs(k_init, method, centre)
    opt_state = _init_states(params, cfg=static["cfg"], total=static["total"])

    def step(state, i, n=None):
        if n is not None and not 1 <= n <= STEP_CHUNK:
            raise ConfigError(f"{n} steps in one call: between 1 and {STEP_CHUNK}")
        params, opt_state, losses = train_step_runs(*state, k_run, np.uint32(i), np.int32(n or 1), data, ids,
                                                    counts, **static)
        return (params, opt_state), (losses[0] if n is None else losses[:n])

    return (params, opt_state), step


#: named stream of the calibration's keys: calibration step i uses fold_in(run key, CALIBRATION_STREAM + i)
#: (meta-training step i uses fold_in(run key, i); a training stays far below 2^30 steps)
CALIBRATION_STREAM = 1 << 30


@dataclasses.dataclass(frozen=True)
class CalibrationConfig:
    """The fit of a method's ``calibrated`` parameters after meta-training (blr's prior-to-noise ratio and noise
    scales): Adam at ``learning_rate`` for ``steps`` meta-batches of the training robots, the rest fixed."""

    steps: int = 500
    learning_rate: float = 0.02

    def __post_init__(self):
        if isinstance(self.steps, bool) or not isinstance(self.steps, int) or self.steps < 1:
            raise ConfigError(f"calibration steps must be a whole number >= 1, got {self.steps}")
        if not 0 < self.learning_rate < 1:
            raise ConfigError(f"calibration learning_rate {self.learning_rate} must be a number in (0, 1)")


@partial(jax.jit, static_argnames=("method", "cfg", "n_query", "draw", "cal"))
def calibrate_runs(params, keys, data: TaskData, ids, counts, *, method: MethodConfig, cfg: TrainConfig,
                   n_query: int, draw: Draw | None, cal: CalibrationConfig = CalibrationConfig()):
    """Fit ``REGISTRY[method.method].calibrated`` of S trained runs (params with a leading axis S, keys (S,),
    ids (S, N) and counts (S,) of their training robots, :func:`step_ids`) on those robots, every other
    parameter fixed: the loss of :func:`armfleet.meta.methods.task_loss` with ``calibrating=True``. Returns the
    params."""
    names = REGISTRY[method.method].calibrated
    opt = optax.adam(cal.learning_rate)

    def one(p, k, i, count):
        fixed = {n: jax.lax.stop_gradient(v) for n, v in p.items() if n not in names}

        def loss(c, kk):
            return _loss({**fixed, **c}, kk, data, i, count, draw, method, cfg, n_query, calibrating=True)

        def body(carry, j):
            c, s = carry
            g = jax.grad(loss)(c, jax.random.fold_in(k, CALIBRATION_STREAM + j))
            u, s = opt.update(g, s, c)
            return (optax.apply_updates(c, u), s), None

        c0 = {n: p[n] for n in names}
        c, _ = jax.lax.scan(body, (c0, opt.init(c0)), jnp.arange(cal.steps, dtype=jnp.uint32))[0]
        return {**p, **c}

    return jax.vmap(one)(params, keys, ids, counts)


class Resume:
    """Where an interrupted training resumes from: ``directory`` holds the training state (params and Adam state
    of every run, a checkpoint of kind ``meta-train-state``) and the metrics so far, saved every ``every`` epochs.

    The step keys depend only on the step index, so a resumed training is bit-identical to an uninterrupted one.
    ``fingerprint`` (JSON-able) identifies the training; a state of another training is refused.
    """

    KIND = "meta-train-state"

    def __init__(self, directory, *, fingerprint, every: int = 25):
        self.directory, self.fingerprint, self.every = Path(directory), fingerprint, every
        self.resumed_from = 0

    def load(self, template):
        """(state, epochs done, metrics) of a saved state shaped like ``template``, or None."""
        if not (self.directory / "config.json").exists():
            return None
        cfg = read_config(self.directory, kind=self.KIND)
        if cfg.get("fingerprint") != self.fingerprint:
            raise ConfigError(f"{str(self.directory)!r} holds the state of another training: rerun with the same "
                              "options, or --overwrite to start afresh")
        state = load_checkpoint(self.directory, template, kind=self.KIND)
        metrics = [json.loads(line) for line in (self.directory / "metrics.jsonl").read_text().splitlines() if line]
        self.resumed_from = int(cfg["epochs_done"])
        return jax.tree_util.tree_map(jnp.asarray, state), self.resumed_from, metrics

    def save(self, state, epochs_done: int, metrics: list) -> None:
        save_checkpoint(self.directory, state, kind=self.KIND, overwrite=True,
                        config={"fingerprint": self.fingerprint, "epochs_done": epochs_done},
                        files={"metrics.jsonl": "".join(json.dumps(m) + "\n" for m in metrics)})


def meta_train_runs(method: MethodConfig, cfg: TrainConfig, data: TaskData, train_ids, *, keys: jax.Array,
                    log=None, resume: Resume | None = None, trained: dict | None = None) -> dict:
    """Independent trainings, one per row of ``train_ids`` (S, n_train) and key (S,), vmapped in one program.

    Returns params with a leading run axis S. ``log(metrics)`` once per epoch with the per-run losses (on a
    resumed training, first once for every epoch done before). With ``resume``, the state is saved every
    ``resume.every`` epochs and an earlier saved state is continued. ``trained``: the params (S, ...) of this
    very training already done as ``REGISTRY[method.method].trained_as`` (the same config, data, ids and keys):
    the training is skipped, this method's own parameters take their initial values (constant during
    meta-training) and are calibrated as after a training; the result is the same bits. Without ``trained``,
    such a method trains as that method does, through its step program (so the two compile one program), and
    is then calibrated: the same bits as a step program of its own gave (compared when it changed, every
    leaf); ``resume`` keeps that method's training state.
    """
    train_ids = np.asarray(train_ids)
    base = REGISTRY[method.method].trained_as
    if trained is None and base is not None:
        trained = meta_train_runs(dataclasses.replace(method, method=base), cfg, data, train_ids, keys=keys,
                                  log=log, resume=resume)
    if trained is not None:
        if base is None:
            raise ConfigError(f"method {method.method!r} is not trained as another method: it trains itself")
        k_init = jax.vmap(lambda k: jax.random.split(k)[0])(keys)
        own = {n: v for n, v in init_runs(k_init, method).items() if n not in trained}
        return _calibrated(method, cfg, data, train_ids, keys, {**trained, **own})
    state, step = make_step(method, cfg, data, train_ids, keys=keys)
    steps_per_epoch = max(1, train_ids.shape[1] // cfg.meta_batch)
    start, metrics = 0, []
    if resume is not None and (saved := resume.load(state)) is not None:
        state, start, metrics = saved
        for m in metrics:
            if log is not None:
                log(m)
    epochs = epochs_for(cfg, train_ids.shape[1])
    i, end = start * steps_per_epoch, epochs * steps_per_epoch
    losses = []  # the steps' losses (S,) of the epoch under way
    while i < end:
        stop = end  # a chunk ends where the state is saved (every resume.every epochs), so saves stay in place
        if resume is not None:
            stop = min(end, (i // steps_per_epoch // resume.every + 1) * resume.every * steps_per_epoch)
        n = min(STEP_CHUNK, stop - i)
        state, chunk = step(state, i, n)
        for loss in np.asarray(chunk):
            losses.append(loss)
            i += 1
            if i % steps_per_epoch:
                continue
            total = losses[0]  # the epoch's mean loss: its steps' float32 losses summed in order
            for loss_j in losses[1:]:
                total = total + loss_j
            losses = []
            epoch = i // steps_per_epoch - 1
            metrics.append({"epoch": epoch, "loss": (total / steps_per_epoch).tolist()})
            if log is not None:
                log(metrics[-1])
        if resume is not None and i % (resume.every * steps_per_epoch) == 0 and i < end:
            resume.save(state, i // steps_per_epoch, metrics)
    return _calibrated(method, cfg, data, train_ids, keys, state[0])


def _calibrated(method: MethodConfig, cfg: TrainConfig, data: TaskData, train_ids, keys, params) -> dict:
    """The trained params of S runs with the method's ``calibrated`` parameters fitted (as they are without)."""
    if not REGISTRY[method.method].calibrated:
        return params
    fdata = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float32), data)
    k_run = jax.vmap(lambda k: jax.random.split(k)[1])(keys)
    ids, counts, draw = step_ids(cfg, fdata, train_ids)
    return calibrate_runs(params, k_run, fdata, ids, counts, method=method, cfg=step_config(cfg),
                          n_query=query_size(cfg, fdata), draw=draw)


def meta_train(method: MethodConfig, cfg: TrainConfig, data: TaskData, train_ids, *, key: jax.Array,
               log=None, resume: Resume | None = None) -> dict:
    """Train ``method`` on the robots ``train_ids``; ``log(metrics)`` once per epoch. Returns the params."""
    single = (lambda m: log({**m, "loss": m["loss"][0]})) if log is not None else None
    params = meta_train_runs(method, cfg, data, np.asarray(train_ids)[None], keys=key[None], log=single,
                             resume=resume)
    return run_params(params, 0)
