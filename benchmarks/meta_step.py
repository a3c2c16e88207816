"""Steady-state time of one meta-training step of the real training code (armfleet.meta.make_step), against a
minimal JAX implementation of the same maths written here, timed in the same process (one step per call
for both; the real code's steps also in chunks of STEP_CHUNK per call, as meta_train_runs runs them).

Usage: python benchmarks/meta_step.py [--method ours|maml|versa|avi|blr] [--meta-batch B] [--end-weight W]
Synthetic data of the paper's shapes (400 robots x 200 trajectories). --runs S times S independent trainings
vmapped in one step (as `armfleet reproduce` runs the splits of a scenario). Prints ms_per_step, and for ours
with --runs 1 the minimal implementation's ms_per_step and the ratio real / minimal (the goal: <= 1.2).
Timing: --rounds R rounds, each timing --steps calls of every step in turn (real, real in chunks, minimal), so
that a drift in the machine's speed falls on all of them alike; each figure is the median over the rounds, and the
ratio is the median of the rounds' own ratios, printed with their range (one block each had given 1.00 and 1.33 in
two runs of the same code on a shared 2-vCPU machine).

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


def warm(step_fn):
    """5 calls of ``step_fn(i) -> array`` (the first compiles)."""
    for i in range(5):
        out = step_fn(i)
    out.block_until_ready()


def timed(step_fn, steps: int, start: int = 100) -> float:
    """ms per call of ``step_fn(i) -> array`` over ``steps`` calls from ``i = start``."""
    t = time.perf_counter()
    for i in range(start, start + steps):
        out = step_fn(i)
    out.block_until_ready()
    return 1000 * (time.perf_counter() - t) / steps


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--method", choices=METHODS, default="ours")
    parser.add_argument("--meta-batch", type=int, default=32)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--runs", type=int, default=1)
    parser.add_argument("--rounds", type=int, default=7, help="interleaved timing rounds (module docstring)")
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

    def chunk(i):  # as meta_train_runs runs them: STEP_CHUNK steps in one call
        box[0], losses = step(box[0], i * STEP_CHUNK, STEP_CHUNK)
        return losses

    # name -> (i -> loss, calls per round, steps per call)
    timings = {"real": (real, args.steps, 1), "chunks": (chunk, max(1, args.steps // STEP_CHUNK), STEP_CHUNK)}
    with_minimal = args.method == "ours" and args.runs == 1
    if with_minimal:
        timings["minimal"] = (minimal_step(data, home, half, cfg), args.steps, 1)
    for fn, _, _ in timings.values():
        warm(fn)
    rounds = {name: [] for name in timings}
    for r in range(args.rounds):
        for name, (fn, calls, per_call) in timings.items():
            rounds[name].append(timed(fn, calls, 100 + r * args.steps) / per_call)
    med = {name: float(np.median(v)) for name, v in rounds.items()}
    print(f"method={args.method} meta_batch={args.meta_batch} runs={args.runs} end_weight={args.end_weight} "
          f"rounds={args.rounds} steps={args.steps}")
    print(f"ms_per_step={med['real']:.3f}  (one step per call; median of the rounds)")
    print(f"ms_per_step_in_chunks={med['chunks']:.3f}  ({STEP_CHUNK} steps per call, as meta_train_runs runs them)")
    if not with_minimal:
        return
    print(f"minimal_ms_per_step={med['minimal']:.3f}")
    for name, label in (("real", "one step per call"), ("chunks", "in chunks")):
        ratios = np.asarray(rounds[name]) / np.asarray(rounds["minimal"])
        print(f"ratio_{name}_over_minimal={np.median(ratios):.2f}  ({label}; "
              f"rounds {ratios.min():.2f}-{ratios.max():.2f}; goal <= 1.2)")


def minimal_step(data, home, half, cfg: TrainConfig):
    """``i -> loss``: one step of the minimal implementation per call, its state kept inside."""
    arrays = (jnp.asarray(data.alpha), jnp.asarray(data.tau),
              jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float32), data.kin),
              jnp.asarray(home, jnp.float32), jnp.asarray(half, jnp.float32), jnp.asarray(data.ends, jnp.float32))
    opt, mstep = minimal_ours_step(arrays, cfg, cfg.query)
    params = init(jax.random.PRNGKey(0), MethodConfig(method="ours"))
    mstate = [params, opt.init(params)]

    def minimal(i):
        mstate[0], mstate[1], loss = mstep(mstate[0], mstate[1], jax.random.PRNGKey(i))
        return loss

    return minimal


if __name__ == "__main__":
    main()
