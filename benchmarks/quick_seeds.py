"""The quick preset's ours in scenarios (a) and (b) with 3 training seeds (the preset itself trains one), under
protocol variants: is a smoke run's one seed typical? The README's Development section (the centred
initialisation, and the stalls it removed).

Variants (comma-separated, each a fresh run directory under --out): ``base`` (the preset as it is), ``plain``
(the first releases' initialisation, ``TrainConfig.centred_init`` False: the initial decoders' hidden biases 0),
``tail`` (the paper preset's rate: Adam 4e-3, decayed over the last 10% of the steps), ``policy`` (the paper
preset's labels alpha' = pi(end position)), ``e300`` (300 epochs, twice the preset's), ``mb32`` (meta-batch 32);
joined with ``-`` they combine (``plain-tail``). Prints each scenario's mean reaching error (cm) with each seed's, no
adaptation's, and each seed's final training loss in (b) (the mean over the last epoch's steps). Then, for the
first variant's run, per training seed of (b), the share of the sub-policy's latents of 2000 workspace goals on
which each hidden unit of ours' generated decoder (8 ReLUs on the 6 latents) is active at initialisation, plain
and centred on those latents' mean (the picking experiment's meta-training stalled on dead units,
``picking.experiment.meta_latents``). With ``--swap``, scenario (b) of ``plain`` is trained again for seed 0 with
one part of its initial parameters taken from seed 2's (``meta.train.init_runs`` patched in this process):
``all``, ``decoder`` (the generated decoders' centre, the hypernetwork's output bias: a He-initialised decoder),
``encoder``, ``hyper-hidden`` (the hypernetwork's hidden layers) and ``hyper-out-w`` (its output weights): how
the plain initialisation's stall was traced to the initial decoder.

Usage: python benchmarks/quick_seeds.py --out DIR [--variants base,plain,tail,policy,e300,mb32] [--seeds 3]
       [--swap]
"""

import argparse
import contextlib
import dataclasses
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import armfleet.meta.train as meta_train
from armfleet.eval.reproduce import PRESETS, Run, reproduce
from armfleet.executors import ExecutorConfig, make_executor
from armfleet.meta.methods import MethodConfig, mlp
from armfleet.models.decoder import unflatten
from armfleet.policy.adapted import load_model
from armfleet.policy.subpolicy import policy_mean
from armfleet.rollout import box_features


def variant_config(name: str, seeds: int = 3):
    quick = PRESETS["quick"]
    parts = set(name.split("-"))
    unknown = parts - {"base", "plain", "tail", "policy", "e300", "mb32"}
    if unknown:
        raise SystemExit(f"unknown variant part(s) {sorted(unknown)}: choose from base, plain, tail, policy, e300, "
                         "mb32")
    train = quick.train
    if "plain" in parts:
        train = dataclasses.replace(train, centred_init=False)
    if "tail" in parts:
        train = dataclasses.replace(train, learning_rate=4e-3, schedule="tail")
    if "e300" in parts:
        train = dataclasses.replace(train, epochs=300)
    if "mb32" in parts:
        train = dataclasses.replace(train, meta_batch=32)
    return dataclasses.replace(quick, train=train, seeds=seeds, scenarios=("a", "b"), methods=("ours",),
                               labels="policy" if "policy" in parts else quick.labels)


QUICK_B = dataclasses.replace(PRESETS["quick"], scenarios=("b",), methods=("ours",))
PLAIN_B = dataclasses.replace(QUICK_B, train=dataclasses.replace(QUICK_B.train, centred_init=False))


def init_key(seed: int) -> jax.Array:
    """The key of ours' initial parameters in scenario (b) for training seed ``seed`` of the quick preset
    (``Run.seed_key``, then key stream 20 and split 0 as ``Run.unit_method`` folds them, and the first half as
    ``meta_train_runs`` splits it)."""
    key = Run(Path("."), QUICK_B, attach=True).seed_key(seed)
    return jax.random.split(jax.random.fold_in(jax.random.fold_in(key, 20), 0))[0]


def final_losses(out: Path, seeds: int) -> list[float]:
    """The final training loss (the last epoch's mean) of ours in (b) for each training seed of the run at out."""
    return [json.loads((out / "units" / "b" / "ours" / f"seed-{k}" / "eval.json").read_text())["curve"][-1][0]
            for k in range(seeds)]


@contextlib.contextmanager
def initialised_by(patched):
    """``meta.train.init_runs`` replaced by ``patched(original, keys, method, centre)`` in this process, for the
    block."""
    original = meta_train.init_runs
    meta_train.init_runs = lambda keys, method, centre=None: patched(original, keys, method, centre)
    try:
        yield
    finally:
        meta_train.init_runs = original


def workspace_latents(run: Path) -> jax.Array:
    """The run's sub-policy latents alpha (2000, 6) of 2000 goals drawn uniformly in its workspace box."""
    model = load_model(run / "models" / "b-ours")
    center, half = model.box
    goals = center + half * np.random.default_rng(0).uniform(-1, 1, (2000, 3))
    return policy_mean(model.policy, box_features(goals, model.box))


def units_at_init(run: Path, seeds: int, centred: bool) -> list[np.ndarray]:
    """Per training seed of (b): the share of 2000 workspace goals on which each hidden unit of the generated
    decoder at z = 0 is active, over the run's sub-policy latents, with ours' initial parameters, plain or
    centred on those latents' mean (meta-training centres on its labels' mean, near it)."""
    alpha = workspace_latents(run)
    shares = []
    for seed in range(seeds):
        cfg = MethodConfig(method="ours")
        params = meta_train.init_runs(init_key(seed)[None], cfg, np.asarray(alpha).mean(0)[None] if centred else None)
        w1, b1, _, _ = unflatten(mlp(meta_train.run_params(params, 0)["hypernet"], jnp.zeros(2, jnp.float32)))
        shares.append(np.sort(np.asarray(jax.nn.relu(alpha @ w1 + b1) > 0).mean(0)))
    return shares


def swap_init(out: Path, part: str, donor: int = 2) -> None:
    """Scenario (b) of the quick preset with the plain initialisation, training seed 0, with ``part`` of its
    initial parameters from seed ``donor``'s (module docstring)."""
    other = meta_train.init_runs(init_key(donor)[None], MethodConfig(method="ours"))

    def patched(original, keys, method, centre):
        mine = original(keys, method, centre)
        if part == "all":
            return other
        if part == "encoder":
            return {**mine, "encoder": other["encoder"]}
        if part == "hyper-hidden":
            return {**mine, "hypernet": other["hypernet"][:-1] + mine["hypernet"][-1:]}
        field = "w" if part == "hyper-out-w" else "b"  # "decoder": the output bias, the decoders' centre
        last = {**mine["hypernet"][-1], field: other["hypernet"][-1][field]}
        return {**mine, "hypernet": mine["hypernet"][:-1] + [last]}

    with initialised_by(patched):
        results = reproduce(out, dataclasses.replace(PLAIN_B, seeds=1), preset="quick")
    print(f"seed 0 with seed {donor}'s initial {part}: (b) ours "
          f"{results['scenarios']['b']['methods']['ours']['mean_cm']:.2f} cm, final training loss "
          f"{final_losses(out, 1)[0]:.1f}")


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", type=Path, required=True, help="a new directory for the runs")
    parser.add_argument("--variants", default="base,plain,tail,policy,e300,mb32")
    parser.add_argument("--seeds", type=int, default=3, help="training seeds per variant")
    parser.add_argument("--swap", action="store_true", help="seed 0 with parts of seed 2's initialisation")
    args = parser.parse_args()
    for name in args.variants.split(","):
        cfg = variant_config(name, args.seeds)
        start = time.perf_counter()
        out = args.out / name
        results = reproduce(out, cfg, preset="quick", executor=make_executor(ExecutorConfig(name="processes")))
        for scenario, summary in results["scenarios"].items():
            ours, none = summary["methods"]["ours"], summary["methods"]["no_adapt"]
            seeds = " / ".join(f"{x:.2f}" for x in ours["seeds"]["mean_cm"])
            print(f"{name:12s} ({scenario}) ours {ours['mean_cm']:.2f} cm ({seeds}), no adaptation "
                  f"{none['mean_cm']:.2f}")
        finals = " / ".join(f"{x:.1f}" for x in final_losses(out, cfg.seeds))
        print(f"{name:12s} (b) final training loss per seed: {finals}; "
              f"{time.perf_counter() - start:.0f} s")
    first = args.out / args.variants.split(",")[0]
    for centred in (False, True):
        for seed, share in enumerate(units_at_init(first, args.seeds, centred)):
            print(f"seed {seed}, {'centred' if centred else 'plain'}: its initial decoder's 8 hidden units active on "
                  f"{np.round(share, 2).tolist()} of the goals; dead {int((share == 0).sum())}")
    if args.swap:
        for part in ("all", "decoder", "encoder", "hyper-hidden", "hyper-out-w"):
            swap_init(args.out / f"swap-{part}", part)


if __name__ == "__main__":
    main()
