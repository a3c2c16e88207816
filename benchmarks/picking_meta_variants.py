"""A meta-training variant of ours on a finished picking run's data and CNN, one restart per seed (restart 0's
keys, as a run without restarts trains), evaluated like the run (the best of 20 sampled policies, the run's
evaluation keys) on the +0 and +2 cm grippers. Variants: ``base`` (the paper preset), ``s8`` (the tool-pose
term on the last 8 commands instead of 5), ``w5`` (its weight 5 instead of 3), ``e4500`` (4500 epochs), ``std``
(every latent the meta-learner sees, of the fleet's motions, the demonstrations and the evaluation scenes,
standardised by the fleet latents' mean and spread: the decoders' input centred, see
benchmarks/picking_dead_units.py).

Usage: python benchmarks/picking_meta_variants.py --run DIR --variant s8
"""

import argparse
import dataclasses
import time
from pathlib import Path

import jax
import numpy as np

from armfleet.checkpoint import load_checkpoint
from armfleet.picking.cnn import init_cnn, predict_latents
from armfleet.picking.experiment import (PRESETS, demonstrations, eval_key, load_data, meta_train, pick_all,
                                         policy_commands, task_data)
from armfleet.picking.robot import picking_robot

BASE = PRESETS["paper"]
VARIANTS = {"base": {}, "s8": dict(end_steps=8), "w5": dict(train=dataclasses.replace(BASE.train, end_weight=5.0)),
            "e4500": dict(train=dataclasses.replace(BASE.train, epochs=4500)), "std": {}}


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--run", type=Path, required=True)
    parser.add_argument("--variant", choices=sorted(VARIANTS), required=True)
    args = parser.parse_args()
    name = args.variant
    cfg = dataclasses.replace(BASE, restarts=1, **VARIANTS[name])
    data = load_data(args.run / "data")
    cnn = load_checkpoint(args.run / "models" / "cnn", init_cnn(jax.random.PRNGKey(0)), kind="picking-cnn")
    lat = {k: np.asarray(predict_latents(cnn, v)) for k, v in data["images"].items()}
    if name == "std":
        fleet = lat["train"][:cfg.fleet_targets]
        mean, sd = fleet.mean(axis=0), fleet.std(axis=0)
        lat = {k: (v - mean) / sd for k, v in lat.items()}
    t = time.time()
    params, final = meta_train(cfg, "ours", task_data(cfg, data, lat["train"][:cfg.fleet_targets]),
                               jax.random.PRNGKey(cfg.seed))
    print(name, "final loss", final.ravel().round(3), f"{time.time() - t:.0f} s", flush=True)
    for g in (0.0, 0.02):
        robot = picking_robot(g)
        support, _ = demonstrations(robot, data, lat["demo"])
        key = jax.random.fold_in(eval_key(jax.random.PRNGKey(cfg.seed), g), 0)  # ours' row of the run's evaluation
        cmds = policy_commands(cfg, "ours", params, robot, support, lat["eval"], key)
        picks = pick_all(g, data["scenes"]["eval"], cmds)
        rates = [100 * np.mean([p["success"] for p in r]) for r in picks]
        print(name, f"gripper {100 * g:+.0f} cm success per seed", np.round(rates, 1).tolist(),
              f"mean {np.mean(rates):.1f}", flush=True)


if __name__ == "__main__":
    main()
