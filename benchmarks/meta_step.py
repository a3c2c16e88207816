"""Steady-state time of one meta-training step of the real training code (armfleet.meta.make_step), against a
minimal JAX implementation of the same maths written here, timed in the same process (one step per call
for both; the real code's steps also in chunks of STEP_CHUNK per call, as meta_train_runs runs them).

Usage: python benchmarks/meta_step.py [--method ours|maml|versa|avi|blr] [--meta-batch B] [--end-weight W]
Synthetic data of the paper's shapes (400 robots x 200 trajectories). --runs S times S independent trainings
vmapped in one step (as `armfleet reproduce` runs the splits of a scenario). Prints ms_per_step, and for ours
with --runs 1 the minimal implementation's ms_per_step and the ratio real / minimal (the goal: <= 1.2).

The minimal step is ours of Eq. 4 written from the paper with nothing of armfleet but the data: sample B robots
and for each 5 support + Q query trajectories, z ~ q(z | support) (encoder 490 -> 128 -> 64 -> 32 -> 4),
phi = hypernet(z) (2 -> 32 -> 64 -> 128 -> 256 -> 938), theta = phi - lr grad L(phi, support) (second order),
loss = L(theta, query) + beta KL, plus end_weight x the squared FK miss of the query ends when --end-weight > 0
(the FK: armfleet's, since the minimal version would be the same product of transforms); one Adam step.
"""

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from armfleet.meta import METHODS, MethodConfig, TaskData, TrainConfig, init, make_step
from armfleet.meta.train import STEP_CHUNK
from armfleet.models.normalize import scales
from armfleet.robots import PLATFORMS, make_fleet, stack_params, tool_points


def minimal_ours_step(data, cfg: TrainConfig, n_query: int):
    """(params, opt_state, key) -> (params, opt_state, loss): Eq. 4 in a few lines (module docstring)."""
    alpha_all, tau_all, kin, home, half, ends_all = data
    opt = optax.adam(cfg.learning_rate)

    def dense(layers, x):
        for layer in layers[:-1]:
            x = jax.nn.relu(x @ layer["w"] + layer["b"])
        return x @ layers[-1]["w"] + layers[-1]["b"]

    def decode(phi, a):
        w1, b1 = phi[:48].reshape(6, 8), phi[48:56]
        w2, b2 = phi[56:840].reshape(8, 98), phi[840:]
        return jax.nn.relu(a @ w1 + b1) @ w2 + b2

    def nll(phi, a, t):
        return jnp.mean((decode(phi, a) - t) ** 2)

    def task(params, rid, k):
        k_idx, k_z = jax.random.split(k)
        idx = jax.random.choice(k_idx, tau_all.shape[1], (5 + n_query,), replace=False)
        a, t = alpha_all[rid, idx], tau_all[rid, idx]
        out = dense(params["encoder"], t[:5].reshape(-1))
        mean, log_var = out[:2], jnp.clip(out[2:], -10.0, 4.0)
        z = mean + jnp.exp(0.5 * log_var) * jax.random.normal(k_z, (2,))
        phi = dense(params["hypernet"], z)
        theta = phi - params["inner_lr"] * jax.grad(nll)(phi, a[:5], t[:5])
        pred = decode(theta, a[5:])
        loss = jnp.mean((pred - t[5:]) ** 2) + cfg.beta * 0.5 * jnp.sum(jnp.exp(log_var) + mean**2 - 1 - log_var)
        if cfg.end_weight > 0:
            robot = jax.tree_util.tree_map(lambda f: f[rid], kin)
            last = pred.reshape(-1, 14, 7)[:, -1] * half[rid] + home[rid]
            miss = jnp.sum((tool_points(robot, last) - ends_all[rid, idx[5:]]) ** 2, axis=-1) / 0.01**2
            loss = loss + cfg.end_weight * jnp.mean(miss)
        return loss

    def loss_fn(params, key):
        k_ids, k_tasks = jax.random.split(key)
        rids = jax.random.choice(k_ids, tau_all.shape[0], (cfg.meta_batch,), replace=False)
        return jnp.mean(jax.vmap(task, in_axes=(None, 0, 0))(params, rids, jax.random.split(k_tasks, cfg.meta_batch)))

    @jax.jit
    def step(params, opt_state, key):
        loss, grads = jax.value_and_grad(loss_fn)(params, key)
        updates, opt_state = opt.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, loss

    return opt, step


def timed(step_fn, steps: int) -> float:
    """ms per call of ``step_fn(i) -> array`` after 5 warm-up calls (compilation)."""
    for i in range(5):
        out = step_fn(i)
    out.block_until_ready()
    t = time.perf_counter()
    for i in range(steps):
        out = step_fn(100 + i)
    out.block_until_ready()
    return 1000 * (time.perf_counter() - t) / steps


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--method", choices=METHODS, default="ours")
    parser.add_argument("--meta-batch", type=int, default=32)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--runs", type=int, default=1)
    parser.add_argument("--end-weight", type=float, default=TrainConfig.end_weight,
                        help="weight of the task-space term (0: the paper's loss alone)")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    robots = make_fleet(PLATFORMS, 100, seed=0)
    home, half = (np.stack(a) for a in zip(*(scales(r) for r in robots)))
    data = TaskData(*(np.asarray(a, np.float32) for a in (
        rng.normal(size=(400, 200, 6)), rng.normal(size=(400, 200, 98)), np.ones((400, 200)))),
        kin=stack_params(robots), home=home, half=half, ends=rng.normal(size=(400, 200, 3)))
    method = MethodConfig(method=args.method)
    cfg = TrainConfig(meta_batch=args.meta_batch, end_weight=args.end_weight)
    ids = np.tile(np.arange(400), (args.runs, 1))
    keys = jax.random.split(jax.random.PRNGKey(0), args.runs)
    state, step = make_step(method, cfg, data, ids, keys=keys)
    box = [state]

    def real(i):
        box[0], loss = step(box[0], i)
        return loss

    ms = timed(real, args.steps)

    def chunk(i):  # as meta_train_runs runs them: STEP_CHUNK steps in one call
        box[0], losses = step(box[0], i * STEP_CHUNK, STEP_CHUNK)
        return losses

    ms_chunked = timed(chunk, max(1, args.steps // STEP_CHUNK)) / STEP_CHUNK
    print(f"method={args.method} meta_batch={args.meta_batch} runs={args.runs} end_weight={args.end_weight}")
    print(f"ms_per_step={ms:.3f}  (one step per call)")
    print(f"ms_per_step_in_chunks={ms_chunked:.3f}  ({STEP_CHUNK} steps per call, as meta_train_runs runs them)")
    if args.method != "ours" or args.runs != 1:
        return
    arrays = (jnp.asarray(data.alpha), jnp.asarray(data.tau),
              jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float32), data.kin),
              jnp.asarray(home, jnp.float32), jnp.asarray(half, jnp.float32), jnp.asarray(data.ends, jnp.float32))
    opt, mstep = minimal_ours_step(arrays, cfg, cfg.query)
    params = init(jax.random.PRNGKey(0), method)
    mstate = [params, opt.init(params)]

    def minimal(i):
        mstate[0], mstate[1], loss = mstep(mstate[0], mstate[1], jax.random.PRNGKey(i))
        return loss

    ms_min = timed(minimal, args.steps)
    print(f"minimal_ms_per_step={ms_min:.3f}")
    print(f"ratio_real_over_minimal={ms / ms_min:.2f}  (goal <= 1.2)")


if __name__ == "__main__":
    main()
