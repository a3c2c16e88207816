"""Adaptation-time variants of ours on a finished picking run, nothing retrained: the run's own setting (the best
of 20 sampled policies by support loss), the best of 100, the mean trajectory of the 20, and 2 or 3 inner gradient
steps instead of the 1 that meta-training used. Same keys as the run's evaluation, so ``best20`` reproduces the
run's ours rows exactly. Grippers +0 and +2 cm, every training seed, the run's evaluation scenes (MuJoCo, 2
processes).

Usage: python benchmarks/picking_adaptation.py --run DIR  (a finished paper-preset run)
"""

import argparse
from multiprocessing import get_context
from pathlib import Path

import jax
import numpy as np

from armfleet.checkpoint import load_checkpoint
from armfleet.meta.baselines import best_sample
from armfleet.meta.methods import MethodConfig, adapt_samples, init, predict_many
from armfleet.picking.experiment import demonstrations, eval_key, load_data, meta_latents, open_run, pick_all
from armfleet.picking.robot import picking_robot
from armfleet.rollout import executed_commands

#: name: (sampled policies, inner steps, how one policy is made of them)
VARIANTS = {"best20": (20, 1, "best"), "best100": (100, 1, "best"), "mean20": (20, 1, "mean"),
            "steps2": (20, 2, "best"), "steps3": (20, 3, "best")}


def success_rates(job) -> list[float]:
    """Per-seed success of commands (seeds, E, 14, 7) on one gripper."""
    run, gripper, commands = job
    picks = pick_all(gripper, load_data(run / "data")["scenes"]["eval"], commands)
    return [float(np.mean([p["success"] for p in row])) for row in picks]


def variant_commands(params, robot, support, latents, key, samples, steps, how) -> np.ndarray:
    """Executed commands (seeds, E, 14, 7) of every seed's policy made as the variant says."""
    mcfg = MethodConfig(method="ours", inner_steps=steps)
    out = []
    for s in range(jax.tree_util.tree_leaves(params)[0].shape[0]):
        p = jax.tree_util.tree_map(lambda a: a[s], params)
        states, losses = adapt_samples(p, support, jax.random.fold_in(key, s), mcfg, n=samples)
        if how == "best":
            one = jax.tree_util.tree_map(lambda a: a[None], best_sample(states, losses))
            tau = np.asarray(predict_many(p, one, latents, mcfg))[0]
        else:  # the mean trajectory of the sampled policies
            tau = np.asarray(predict_many(p, states, latents, mcfg)).mean(axis=0)
        out.append(executed_commands(robot, np.asarray(tau, np.float64)))
    return np.stack(out)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--run", type=Path, required=True)
    run = parser.parse_args().run
    cfg, data, _, _, latents = open_run(run)
    latents = meta_latents(cfg, latents, "ours")  # what the run's ours saw
    template = jax.vmap(lambda k: init(k, MethodConfig(method="ours")))(
        jax.random.split(jax.random.PRNGKey(0), cfg.seeds))
    params = load_checkpoint(run / "models" / "ours", template, kind="picking-meta")
    jobs, names = [], []
    for gripper in (0.0, 0.02):
        robot = picking_robot(gripper)
        support, _ = demonstrations(robot, data, latents["demo"])
        # the run's evaluation key of this gripper, and ours' row (the first method)
        key = jax.random.fold_in(eval_key(jax.random.PRNGKey(cfg.seed), gripper), 0)
        for name, (samples, steps, how) in VARIANTS.items():
            jobs.append((run, gripper, variant_commands(params, robot, support, latents["eval"], key, samples, steps,
                                                        how)))
            names.append((gripper, name))
    with get_context("spawn").Pool(2) as pool:
        for (gripper, name), rates in zip(names, pool.imap(success_rates, jobs)):
            print(f"gripper {100 * gripper:+.0f} cm {name:8s} success per seed "
                  f"{np.round(100 * np.array(rates), 1).tolist()} mean {100 * np.mean(rates):.1f}%", flush=True)


if __name__ == "__main__":
    main()
