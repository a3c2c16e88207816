"""Why some picking meta-trainings get stuck: dead hidden units of the generated decoders.

Re-runs the first epochs of chosen meta-training restarts of ours (the run's own keys, data and CNN latents; the
same program as the run, fewer runs vmapped beside each other, so the losses agree with the run's log at epoch 0
and drift by float rounding after) and counts, for 50 draws of the task latent from the prior, how many of the
decoder's 8 hidden ReLU units are inactive for all of the fleet's 200 training latents (``--epochs 0``: at
initialisation). The latents are what the run's meta-learners saw (armfleet.picking.experiment.meta_latents);
``--raw``: the CNN's own latents, as the previous release fed them. Measured on the previous release's paper run
(3 restarts, raw latents): 1-4 dead at initialisation in the nine restarts (the CNN's latents have offsets up to
4.8 against spreads of 0.3-1.4, and the decoders' first layer is initialised for centred inputs); seed 1's stuck
restart 6.4 after 60 epochs. On this release's committed run (one training per seed): 3 / 3 / 2 with ``--raw``,
0 / 0 / 0 standardised.

Usage: python benchmarks/picking_dead_units.py --run DIR [--runs 0 1 2] [--epochs 60] [--raw]
(run index = seed * restarts + restart, restarts as the run's config says)
"""

import argparse
import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from armfleet.meta.methods import MethodConfig, mlp
from armfleet.meta.train import make_step
from armfleet.models.decoder import HIDDEN, unflatten
from armfleet.picking.experiment import meta_latents, open_run, restart_keys, task_data


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--run", type=Path, required=True)
    parser.add_argument("--runs", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--epochs", type=int, default=60)
    parser.add_argument("--raw", action="store_true", help="the CNN's own latents, not the standardised ones")
    args = parser.parse_args()
    cfg, data, _, _, latents = open_run(args.run)
    if args.raw:
        cfg = dataclasses.replace(cfg, standardize_latents=())
    latents = meta_latents(cfg, latents, "ours")["train"][:cfg.fleet_targets]
    keys = restart_keys(jax.random.PRNGKey(cfg.seed), cfg.seeds, cfg.restarts)[np.array(args.runs)]
    ids = np.tile(np.arange(cfg.fleet), (len(args.runs), 1))
    state, step = make_step(MethodConfig(method="ours"), cfg.train, task_data(cfg, data, latents), ids, keys=keys)
    per_epoch, i = cfg.fleet // cfg.train.meta_batch, 0
    for epoch in range(args.epochs):
        total = 0.0
        for _ in range(per_epoch):
            state, loss = step(state, i)
            total, i = total + loss, i + 1
        if epoch in (0, 9, args.epochs - 1) or epoch % 20 == 19:
            print(f"epoch {epoch}: loss {np.round(np.asarray(total) / per_epoch, 1).tolist()}", flush=True)
    z = jnp.asarray(np.random.default_rng(0).normal(size=(50, 2)), jnp.float32)
    for r, run in enumerate(args.runs):
        params = jax.tree_util.tree_map(lambda a, r=r: a[r], state[0])
        dead = []
        for phi in jax.vmap(lambda z: mlp(params["hypernet"], z))(z):
            w1, b1, _, _ = unflatten(phi)
            dead.append(int(jnp.sum(jnp.all(jnp.asarray(latents) @ w1 + b1 <= 0, axis=0))))
        print(f"run {run} (seed {run // cfg.restarts}, restart {run % cfg.restarts}): dead hidden units of {HIDDEN}, "
              f"mean {np.mean(dead):.2f}, max {max(dead)} over 50 task draws")


if __name__ == "__main__":
    main()
