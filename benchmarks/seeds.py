"""Reaching error of meta-learners over several training seeds, on the data, VAE and sub-policy of a finished
`armfleet reproduce` run (the same protocol as the run: its novel robots, 5 demonstrations, 20 sampled
policies, its held-out goals). Seed s changes the meta-training (initialisation, task sampling), the support
draw and the sampling; seed 0 is the run's own.

Usage: python benchmarks/seeds.py RUN [--methods ours,blr] [--scenario b] [--seeds 3]
"""

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from armfleet.data import TargetConfig, load_dataset, sample_targets
from armfleet.eval import labels, reaching_errors, splits
from armfleet.eval.scenarios import stack_train_ids
from armfleet.meta import REGISTRY, MethodConfig, Support, TrainConfig, adapt_samples, meta_train_runs, task_data
from armfleet.meta.methods import predict_many
from armfleet.policy import features, policy_mean
from armfleet.policy.reference import load_policy, load_vae
from armfleet.robots.ik import robot_id


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("run", type=Path)
    parser.add_argument("--methods", default="ours,blr")
    parser.add_argument("--scenario", default="b")
    parser.add_argument("--seeds", type=int, default=3)
    args = parser.parse_args()
    cfg = json.loads((args.run / "config.json").read_text())
    ds = load_dataset(args.run / "data")
    vae, ref = load_vae(args.run / "vae")
    policy, _ = load_policy(args.run / "policy")
    data, _ = task_data(ds, vae, ref)
    t = cfg["data"]["targets"]
    center, half = np.asarray(t["center"]), np.asarray(t["half_extents"])
    key = jax.random.PRNGKey(cfg["seed"])
    goals = sample_targets(TargetConfig(count=cfg["held_out_goals"], center=tuple(center), half_extents=tuple(half)),
                           key=jax.random.fold_in(key, 12))
    alpha = np.asarray(policy_mean(policy, features(jnp.asarray(goals, jnp.float32), *(jnp.asarray(b, jnp.float32)
                                                                                         for b in (center, half)))))
    split_list = splits(ds.robots, args.scenario, cfg["n_test"])
    ids = stack_train_ids(split_list)
    names = labels(ds.robots, cfg["n_test"])
    train = TrainConfig(**cfg["train"])
    for method in args.methods.split(","):
        mcfg = MethodConfig(method=method)
        per_seed = []
        for seed in range(args.seeds):
            start = time.perf_counter()
            # seed 0 reproduces the run's own keys (eval/reproduce.py); seed s folds s into each stream
            base = key if seed == 0 else jax.random.fold_in(key, 1000 + seed)
            keys = jax.vmap(lambda s: jax.random.fold_in(jax.random.fold_in(base, 20), s))(jnp.arange(len(ids)))
            params = meta_train_runs(mcfg, train, data, ids, keys=keys)
            errors = {}
            for s, split in enumerate(split_list):
                p = jax.tree_util.tree_map(lambda a: a[s], params)
                for r in split.test:
                    valid = np.flatnonzero(ds.valid[r])
                    k = jax.random.fold_in(jax.random.fold_in(base, 13), robot_id(ds.robots[r]))
                    pick = np.asarray(jax.random.choice(k, valid, (5,), replace=False))
                    sup = Support(jnp.asarray(data.alpha[r, pick], jnp.float32),
                                  jnp.asarray(data.tau[r, pick], jnp.float32))
                    k = jax.random.fold_in(jax.random.fold_in(base, 30), robot_id(ds.robots[r]))
                    n = 1 if REGISTRY[method].single_solution else 20
                    states, _ = adapt_samples(p, sup, k, mcfg, n)
                    errors[names[r]] = float(100 * reaching_errors(ds.robots[r], predict_many(
                        p, states, alpha, mcfg), goals).mean())
            per_seed.append(np.mean(list(errors.values())))
            print(f"{args.scenario} {method} seed {seed}: {per_seed[-1]:.2f} cm over {len(errors)} novel robots "
                  f"(worst {max(errors, key=errors.get)} {max(errors.values()):.2f}), "
                  f"{time.perf_counter() - start:.0f} s", flush=True)
        v = np.array(per_seed)
        print(f"{args.scenario} {method}: mean {v.mean():.2f} cm over {len(v)} seeds, range {v.min():.2f} .. "
              f"{v.max():.2f}", flush=True)


if __name__ == "__main__":
    main()
