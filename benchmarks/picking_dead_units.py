"""Why some picking meta-trainings get stuck: dead hidden units of the generated decoders.

Re-runs the first epochs of chosen meta-training restarts of ours (the run's own keys, data and CNN latents; the
same program as the run, fewer runs vmapped beside each other, so the losses agree with the run's log at epoch 0
and drift by float rounding after) and counts, for 50 draws of the task latent from the prior, how many of the
decoder's 8 hidden ReLU units are inactive for all of the fleet's 200 training latents (``--epochs 0``: at
initialisation). Measured on the committed run: 1-4 dead at initialisation in the nine restarts (the CNN's
latents have offsets up to 4.8 against spreads of 0.3-1.4, and the decoders' first layer is initialised for
centred inputs); seed 1's stuck restart 6.4 after 60 epochs.

Usage: python benchmarks/picking_dead_units.py --run DIR [--runs 2 3 4 5] [--epochs 60]
(run index = seed * restarts + restart: with the paper preset's 3 restarts, 3 4 5 are seed 1's)
"""

import argparse
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from armfleet.checkpoint import load_checkpoint
from armfleet.meta.methods import MethodConfig, mlp
from armfleet.meta.train import make_step
from armfleet.models.decoder import HIDDEN, unflatten
from armfleet.picking.cnn import init_cnn, predict_latents
from armfleet.picking.experiment import PRESETS, load_data, restart_keys, task_data


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--run", type=Path, required=True)
    parser.add_argument("--runs", type=int, nargs="+", default=[2, 3, 4, 5])
    parser.add_argument("--epochs", type=int, default=60)
    args = parser.parse_args()
    cfg = PRESETS["paper"]
    data = load_data(args.run / "data")
    cnn = load_checkpoint(args.run / "models" / "cnn", init_cnn(jax.random.PRNGKey(0)), kind="picking-cnn")
    latents = predict_latents(cnn, data["images"]["train"][:cfg.fleet_targets])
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
