"""blr's task-space step (:func:`armfleet.meta.methods.blr_task_space`) on the trained models of a finished
paper-preset run, nothing retrained: the README's "blr's task-space step" experiment.

For each training seed and novel robot of the scenario, blr adapts as the run does (``adapt_policies``, the run's
support sets: the calibrated description and the run's 200 workspace goals) and the script prints, means over
robots and seeds, with each seed's mean:

* the reaching error of the posterior mean before the step (blr as the previous release adapted) and with it at
  each task-space noise scale given (``--task-noise``, mm; the library's default is TASK_NOISE);
* the coverage of blr's 90% predictive region at the library's default: the draws' Gaussian widened by the
  step's leftover variance (``end_noise``), and the draws' Gaussian alone;
* the worst robot's error.

Usage: python benchmarks/blr_task_space.py --run DIR --scenario a|b|c|d20 [--task-noise 2 3 5] [--seeds N]
"""

import argparse
import time

import jax
import numpy as np

from armfleet.eval.metrics import coverage90, executed_ends
from armfleet.meta.methods import (TASK_NOISE, MethodConfig, _blr_new_robot, adapt_policies, blr_task_space,
                                   end_noise, predict_many)
from paper_run import adaptations, open_blr_run

MCFG = MethodConfig(method="blr")


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--run", required=True)
    parser.add_argument("--scenario", default="b", choices=("a", "b", "c", "d20"))
    parser.add_argument("--task-noise", type=float, nargs="*", default=[], help="other noise scales (mm)")
    parser.add_argument("--seeds", type=int, default=None, help="the first N training seeds (default: all)")
    args = parser.parse_args()
    start = time.perf_counter()
    run, cfg, split_list, ids = open_blr_run(args.run, args.scenario)
    seeds = cfg.seeds if args.seeds is None else min(args.seeds, cfg.seeds)
    noises = [TASK_NOISE * 1e3] + [n for n in args.task_noise if n != TASK_NOISE * 1e3]
    rows = []
    for seed, r, p, sup, k in adaptations(run, args.run, args.scenario, split_list, ids, MCFG, seeds):
        states, _, draws = adapt_policies(p, sup, k, MCFG, cfg.samples)
        theta, g, log_noise, _ = _blr_new_robot(p, sup, jax.random.split(k)[0], MCFG)
        errors = [run._errors_cm(r, predict_many(p, theta[None], run.goal_alpha, MCFG))[0],
                  run._errors_cm(r, predict_many(p, states, run.goal_alpha, MCFG))[0]]
        for n in noises[1:]:
            other = blr_task_space(theta, g, log_noise, sup.nominal, sup.workspace, noise=n * 1e-3)[0]
            errors.append(run._errors_cm(r, predict_many(p, other[None], run.goal_alpha, MCFG))[0])
        ends = executed_ends(run.ds.robots[r], predict_many(p, draws, run.goal_alpha, MCFG))
        rows.append([seed, *errors, coverage90(ends, run.goals, end_noise(p, sup, k, MCFG)),
                     coverage90(ends, run.goals)])
    rows = np.array(rows, np.float64)

    def figure(col):
        per = " / ".join(f"{rows[rows[:, 0] == k, col].mean():.2f}" for k in range(seeds))
        return f"{rows[:, col].mean():.2f} cm ({per}; worst robot {rows[:, col].max():.2f})"

    print(f"scenario {args.scenario}, {len(rows)} robot x seed adaptations, {time.perf_counter() - start:.0f} s:")
    print(f"  blr without the task-space step: {figure(1)}")
    for i, n in enumerate(noises):
        print(f"  with it, noise {n:g} mm{' (the default)' if i == 0 else ''}: {figure(2 + i)}")
    print(f"  coverage of the 90% region: {100 * rows[:, -2].mean():.1f}% (the draws alone "
          f"{100 * rows[:, -1].mean():.1f}%)")


if __name__ == "__main__":
    main()
