"""blr's prior-to-noise ratio, chosen several ways, on the trained models of a finished paper-preset run (nothing is
retrained): the README's table "blr's ratio". For each training seed and novel robot of the scenario, ours'
adapted decoder is the prior (as in the run), and the posterior mean is evaluated over the run's held-out goals
at the ratio that each rule picks from the log-ratios -8, -7.5, ..., 8 (and at the calibrated one):

* calibrated: the ratio fitted on the training robots (the previous release);
* down (blr's rule, :func:`armfleet.meta.methods.blr_task_ratio`, on its own grid from the calibrated ratio down):
  the least leave-one-out task-space miss through the nominal description;
* up or down: the same over the whole grid;
* joint space: the least leave-one-out miss of the left-out demonstration's last command in joint space;
* evidence: the largest marginal likelihood of the 5 demonstrations (the ratio and a noise scale, type-II ML);
* hindsight: the ratio with the least error on the held-out goals (not a rule: a bound on what the ratio gives).

Usage: python benchmarks/blr_ratio.py --run DIR --scenario b|c   (DIR: `armfleet reproduce --preset paper` output)
"""

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from armfleet.meta.methods import (MethodConfig, _features, _leave_one_out, _ours_adapt, blr_loo_miss,
                                   blr_posterior, blr_task_ratio, predict_many)
from armfleet.models.decoder import decode, unflatten
from armfleet.robots.ik import robot_id
from paper_run import blr_models, open_blr_run

GRID = jnp.arange(-8.0, 8.01, 0.5, dtype=jnp.float32)
RULES = ("calibrated", "down", "up or down", "joint space", "evidence", "hindsight")


@jax.jit
def _posteriors(phi, sup):
    return jax.vmap(lambda g: blr_posterior(phi, sup, g)[0])(GRID)


@jax.jit
def _criteria(phi, sup, log_noise):
    """(task-space LOO miss, joint-space LOO miss of the last command, log evidence) over GRID."""
    w1, b1, _, _ = unflatten(phi)
    h = _features(w1, b1, sup.alpha)
    task = jax.vmap(lambda g: blr_loo_miss(phi, sup, g))(GRID)

    def joint(g):
        thetas, _ = _leave_one_out(phi, sup, g)
        pred = jax.vmap(decode)(thetas, sup.alpha)
        return jnp.mean((pred - sup.tau)[:, -7:] ** 2)

    def evidence(g):  # T_j ~ N(H W0_j, kappa sigma_j^2 (I + H H^T / rho)), kappa profiled out
        r = sup.tau - decode(phi, sup.alpha)
        c = jnp.eye(5) + h @ h.T / jnp.exp(g)
        kappa = jnp.mean(jnp.sum(r * jnp.linalg.solve(c, r), axis=0) / jnp.exp(log_noise)) / 5
        return -0.5 * (98 * 5 * jnp.log(kappa) + 98 * jnp.linalg.slogdet(c)[1])

    return task, jax.vmap(joint)(GRID), jax.vmap(evidence)(GRID)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--run", required=True)
    parser.add_argument("--scenario", default="b", choices=("a", "b", "c", "d20"))
    args = parser.parse_args()
    run, cfg, split_list, ids = open_blr_run(args.run, args.scenario)
    mcfg = MethodConfig(method="blr")
    per_seed = {rule: [] for rule in RULES}
    for seed in range(cfg.seeds):
        key, params = blr_models(run, args.run, args.scenario, seed, ids, mcfg)
        errs = {rule: [] for rule in RULES}
        for s, split in enumerate(split_list):
            p = jax.tree_util.tree_map(lambda a: a[s], params)
            for r in split.test:
                sup = run.support(r, seed)
                k = jax.random.fold_in(jax.random.fold_in(key, 30), robot_id(run.ds.robots[r]))
                phi, _ = _ours_adapt(p, sup, jax.random.split(k)[0], mcfg)  # blr's prior, as in the run
                grid_err = np.asarray(run._errors_cm(r, predict_many(p, _posteriors(phi, sup), run.goal_alpha, mcfg)))
                cal_theta = blr_posterior(phi, sup, p["log_ratio"])[0][None]
                task, joint, ev = (np.asarray(x) for x in _criteria(phi, sup, p["log_noise"]))
                down = blr_posterior(phi, sup, blr_task_ratio(p, phi, sup))[0][None]  # blr's own rule
                errs["calibrated"].append(run._errors_cm(r, predict_many(p, cal_theta, run.goal_alpha, mcfg))[0])
                errs["down"].append(run._errors_cm(r, predict_many(p, down, run.goal_alpha, mcfg))[0])
                errs["up or down"].append(grid_err[np.argmin(task)])
                errs["joint space"].append(grid_err[np.argmin(joint)])
                errs["evidence"].append(grid_err[np.argmax(ev)])
                errs["hindsight"].append(grid_err.min())
        for rule in RULES:
            per_seed[rule].append(float(np.mean(errs[rule])))
    print(f"scenario {args.scenario}, blr's posterior mean over the held-out goals (cm), per training seed:")
    for rule in RULES:
        print(f"  {rule:12s} {np.mean(per_seed[rule]):.2f} ({' / '.join(f'{e:.2f}' for e in per_seed[rule])})")


if __name__ == "__main__":
    main()
