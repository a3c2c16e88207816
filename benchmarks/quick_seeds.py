"""The quick preset's ours in scenarios (a) and (b) with 3 training seeds (the preset itself trains one), under
protocol variants: is a smoke run's one seed typical? The README's "One slow test fails" paragraph.

Variants (comma-separated, each a fresh run directory under --out): ``base`` (the preset as it is), ``tail`` (the
paper preset's rate: Adam 4e-3, decayed over the last 10% of the steps), ``policy`` (the paper preset's labels
alpha' = pi(end position)), ``e300`` (300 epochs, twice the preset's), ``mb32`` (meta-batch 32); joined with
``-`` they combine (``policy-tail``). Prints each scenario's mean reaching error (cm) with each seed's, no
adaptation's, and each seed's final training loss in (b) (the mean over the last epoch's steps). Then, for the
first variant's run, the hidden units of ours' generated decoder (8 ReLUs on the 6 latents) that start dead, at
initialisation, over the sub-policy's latents of 2000 workspace goals, per training seed of (b): the picking
experiment's meta-training stalled that way (``picking.experiment.meta_latents``).

Usage: python benchmarks/quick_seeds.py --out DIR [--variants base,tail,policy,e300,mb32]
"""

import argparse
import dataclasses
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from armfleet.eval.reproduce import PRESETS, reproduce
from armfleet.eval.reproduce import SEED_STREAM
from armfleet.executors import ExecutorConfig, make_executor
from armfleet.meta.methods import MethodConfig, init, mlp
from armfleet.models.decoder import unflatten
from armfleet.policy.adapted import load_model
from armfleet.policy.subpolicy import policy_mean
from armfleet.rollout import box_features


def variant_config(name: str):
    quick = PRESETS["quick"]
    parts = set(name.split("-"))
    unknown = parts - {"base", "tail", "policy", "e300", "mb32"}
    if unknown:
        raise SystemExit(f"unknown variant part(s) {sorted(unknown)}: choose from base, tail, policy, e300, mb32")
    train = quick.train
    if "tail" in parts:
        train = dataclasses.replace(train, learning_rate=4e-3, schedule="tail")
    if "e300" in parts:
        train = dataclasses.replace(train, epochs=300)
    if "mb32" in parts:
        train = dataclasses.replace(train, meta_batch=32)
    return dataclasses.replace(quick, train=train, seeds=3, scenarios=("a", "b"), methods=("ours",),
                               labels="policy" if "policy" in parts else quick.labels)


def dead_units_at_init(run: Path, seeds: int = 3) -> list[int]:
    """Per training seed of (b): hidden units of the generated decoder at z = 0 that no latent of the run's
    sub-policy over 2000 workspace goals activates, with ours' initial parameters as the run draws them (the run
    key's seed stream, key stream 20, split 0, its first half: ``Run.unit_method``, ``meta_train_runs``)."""
    model = load_model(run / "models" / "b-ours")
    center, half = model.box
    goals = center + half * np.random.default_rng(0).uniform(-1, 1, (2000, 3))
    alpha = policy_mean(model.policy, box_features(goals, model.box))
    run_key, dead = jax.random.PRNGKey(0), []
    for seed in range(seeds):
        key = run_key if seed == 0 else jax.random.fold_in(run_key, SEED_STREAM + seed)
        key = jax.random.fold_in(jax.random.fold_in(key, 20), 0)
        params = init(jax.random.split(key)[0], MethodConfig(method="ours"))
        w1, b1, _, _ = unflatten(mlp(params["hypernet"], jnp.zeros(2, jnp.float32)))
        dead.append(int((~np.asarray(jax.nn.relu(alpha @ w1 + b1) > 0).any(0)).sum()))
    return dead


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", type=Path, required=True, help="a new directory for the runs")
    parser.add_argument("--variants", default="base,tail,policy,e300,mb32")
    args = parser.parse_args()
    for name in args.variants.split(","):
        cfg = variant_config(name)
        start = time.perf_counter()
        out = args.out / name
        results = reproduce(out, cfg, preset="quick", executor=make_executor(ExecutorConfig(name="processes")))
        for scenario, summary in results["scenarios"].items():
            ours, none = summary["methods"]["ours"], summary["methods"]["no_adapt"]
            seeds = " / ".join(f"{x:.2f}" for x in ours["seeds"]["mean_cm"])
            print(f"{name:12s} ({scenario}) ours {ours['mean_cm']:.2f} cm ({seeds}), no adaptation "
                  f"{none['mean_cm']:.2f}")
        finals = []
        for k in range(cfg.seeds):
            curve = json.loads((out / "units" / "b" / "ours" / f"seed-{k}" / "eval.json").read_text())["curve"]
            finals.append(f"{curve[-1][0]:.1f}")
        print(f"{name:12s} (b) final training loss per seed: {' / '.join(finals)}; "
              f"{time.perf_counter() - start:.0f} s")
    first = args.out / args.variants.split(",")[0]
    print(f"dead hidden units of 8 at initialisation, per seed of (b): {dead_units_at_init(first)}")


if __name__ == "__main__":
    main()
