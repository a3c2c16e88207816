"""A meta-training variant of ours on a finished picking run's data and CNN, one restart per seed (restart 0's
keys, as a run without restarts trains), evaluated like the run (the best of 20 sampled policies, the run's
evaluation keys) on the +0 and +2 cm grippers. Variants: ``base`` (the paper preset, whose meta-learners see the
latents standardised: armfleet.picking.experiment.meta_latents), ``raw`` (the CNN's latents as they are, the
previous release), ``s8`` (the tool-pose term on the last 8 commands instead of 5), ``w5`` (its weight 5 instead
of 3), ``e4500`` (4500 epochs). ``--restart R`` trains restart R's keys instead of restart 0's.

Usage: python benchmarks/picking_meta_variants.py --run DIR --variant s8 [--restart 1]
"""

import argparse
import dataclasses
import time
from pathlib import Path

import jax
import numpy as np

from armfleet.picking.experiment import (PRESETS, demonstrations, eval_key, meta_latents, meta_train, open_run,
                                         pick_all, policy_commands, restart_keys, task_data)
from armfleet.picking.robot import picking_robot

BASE = PRESETS["paper"]
VARIANTS = {"base": {}, "s8": dict(end_steps=8), "w5": dict(train=dataclasses.replace(BASE.train, end_weight=5.0)),
            "e4500": dict(train=dataclasses.replace(BASE.train, epochs=4500)), "raw": dict(standardize_latents=())}


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--run", type=Path, required=True)
    parser.add_argument("--variant", choices=sorted(VARIANTS), required=True)
    parser.add_argument("--restart", type=int, default=0)
    args = parser.parse_args()
    name = args.variant
    cfg = dataclasses.replace(BASE, restarts=1, **VARIANTS[name])
    _, data, _, _, lat = open_run(args.run)
    lat = meta_latents(cfg, lat, "ours")
    # restart R of every seed: the keys a run with R + 1 restarts gives it, as one restart's program trains them
    keys = restart_keys(jax.random.PRNGKey(cfg.seed), cfg.seeds, args.restart + 1)[args.restart::args.restart + 1]
    t = time.time()
    params, final = meta_train(cfg, "ours", task_data(cfg, data, lat["train"][:cfg.fleet_targets]),
                               jax.random.PRNGKey(cfg.seed), keys=keys)
    name = f"{name} (restart {args.restart})"
    print(name, "final loss", final.ravel().round(3), f"{time.time() - t:.0f} s", flush=True)
    for g in (0.0, 0.02):
        robot = picking_robot(g)
        support, _ = demonstrations(robot, data, lat["demo"])
        key = jax.random.fold_in(eval_key(jax.random.PRNGKey(cfg.seed), g), 0)  # ours' row of the run's evaluation
        cmds = policy_commands(cfg, "ours", params, robot, support, lat["eval"], key)
        picks = pick_all(g, data["scenes"]["eval"], cmds)
        rates = [100 * np.mean([p["success"] for p in r]) for r in picks]
        collisions = [100 * np.mean([p["collision"] for p in r]) for r in picks]
        miss = [100 * np.mean([p["grasp_error"] for p in r]) for r in picks]
        print(name, f"gripper {100 * g:+.0f} cm success per seed", np.round(rates, 1).tolist(),
              f"mean {np.mean(rates):.1f}; collision stops (%)", np.round(collisions, 1).tolist(),
              "grasp-point error (cm)", np.round(miss, 2).tolist(), flush=True)


if __name__ == "__main__":
    main()
