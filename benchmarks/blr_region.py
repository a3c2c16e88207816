"""blr's 90% predictive region, built several ways, on the trained models of a finished paper-preset run (nothing is
retrained): the README's "blr's region" experiment of the previous release, blr's posterior *before* its task-space
step (:func:`armfleet.meta.methods.blr_task_space`; benchmarks/blr_task_space.py measures blr with it). For each
training seed and novel robot of the scenario: ours' adapted decoder is the prior, the ratio is blr's own
(:func:`armfleet.meta.methods.blr_task_ratio`), the point policy is the posterior mean, and 20 posterior draws give
the region. Printed, means over robots and
seeds:

* the posterior mean's error on the run's held-out goals (cm);
* the leave-one-out task-space miss at the chosen ratio (:func:`armfleet.meta.methods.blr_loo_miss`), and the
  nested one: for each demonstration, the ratio chosen by leave-one-out on the other 4 alone, then the posterior
  given those 4 predicts it (no selection on the demonstration it predicts), mean and root mean square (cm);
* the draws' spread (root mean square distance of their executed end positions from their mean, cm);
* coverage of the 90% region (:func:`armfleet.eval.metrics.coverage90`): the draws' Gaussian, as in the run; that
  Gaussian widened by the nested misses' variance, s^2 I with s^2 = mean_i |e_i|^2 / 3; and s^2 I alone around
  the draws' mean.

``--noise run`` draws as the run does (the noise scale of the left-out residuals, blr_loo_noise_scale);
``--noise kappa`` with the model's own scale from all 5 demonstrations (blr_noise_scale, the training robots' form).

Usage: python benchmarks/blr_region.py --run DIR --scenario a|b|c|d20 [--noise run|kappa]
"""

import argparse
import functools

import jax
import jax.numpy as jnp
import numpy as np

from armfleet.eval.metrics import chi2_3_90, coverage90, executed_ends
from armfleet.meta.methods import (RATIO_FLOOR, RATIO_STEP, RATIO_STEPS, MethodConfig, _ours_adapt, _task_log_noise,
                                   blr_loo_miss, blr_loo_noise_scale, blr_posterior, blr_sample, blr_task_ratio,
                                   nominal_miss, predict_many)
from paper_run import adaptations, open_blr_run

MCFG = MethodConfig(method="blr")
K = 5


def _miss(phi, sup, log_ratio, weights, i):
    """Tool-point miss (m) through the nominal description of demonstration i's last command, predicted by the
    posterior given the demonstrations of ``weights`` (K, 1)."""
    theta, _ = blr_posterior(phi, sup, log_ratio, weights=weights)
    return nominal_miss(theta, sup.alpha[i], sup.tau[i], sup.nominal)


@jax.jit
def nested_misses(p, phi, sup):
    """(K,) misses (m): demonstration i predicted by the posterior given the other K - 1 at the ratio that
    leave-one-out among those K - 1 alone chooses (blr's grid from the calibrated ratio down)."""
    cal = p["log_ratio"]
    grid = jnp.minimum(cal, jnp.maximum(cal - RATIO_STEP * jnp.arange(RATIO_STEPS, dtype=cal.dtype), RATIO_FLOOR))
    eye = jnp.eye(K)

    def outer(i):
        others = 1.0 - eye[i]
        inner = jax.vmap(lambda j: jax.vmap(
            lambda g: _miss(phi, sup, g, (others * (1.0 - eye[j]))[:, None], j))(grid))(jnp.arange(K))  # (K, grid)
        score = jnp.sum(inner * others[:, None], axis=0) / (K - 1)
        return _miss(phi, sup, grid[jnp.argmin(score)], others[:, None], i)

    return jax.vmap(outer)(jnp.arange(K))


@functools.partial(jax.jit, static_argnames=("noise",))
def draws(p, sup, key, noise):
    """The run's 20 draws (the same keys as blr's ``sample``), with the noise scale ``noise``."""
    def one(k):
        k_z, k_w = jax.random.split(k)
        phi, _ = _ours_adapt(p, sup, k_z, MCFG)
        log_ratio = blr_task_ratio(p, phi, sup)
        theta, g = blr_posterior(phi, sup, log_ratio)
        if noise == "run":
            log_noise = p["log_noise"] + jnp.log(blr_loo_noise_scale(phi, sup, log_ratio, p["log_noise"]))
        else:
            log_noise = _task_log_noise(p, theta, sup)
        return blr_sample(theta, g, log_noise, k_w)

    return jax.vmap(one)(jax.random.split(key, 20))


def region_cover(ends, goals, s2):
    """Coverage of the draws' 90% Gaussian widened by s2 I (m^2), and of s2 I alone around the draws' mean."""
    mu = ends.mean(axis=0)
    d = ends - mu
    cov = np.einsum("sgi,sgj->gij", d, d) / (ends.shape[0] - 1) + s2 * np.eye(3)
    e = goals - mu
    widened = np.mean(np.einsum("gi,gij,gj->g", e, np.linalg.inv(cov), e) <= chi2_3_90())
    alone = np.mean(np.sum(e * e, axis=-1) / s2 <= chi2_3_90())
    return float(widened), float(alone)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--run", required=True)
    parser.add_argument("--scenario", default="b", choices=("a", "b", "c", "d20"))
    parser.add_argument("--noise", default="run", choices=("run", "kappa"))
    args = parser.parse_args()
    run, cfg, split_list, ids = open_blr_run(args.run, args.scenario)
    rows = []
    for seed, r, p, sup, k in adaptations(run, args.run, args.scenario, split_list, ids, MCFG, cfg.seeds):
        phi, _ = _ours_adapt(p, sup, jax.random.split(k)[0], MCFG)
        log_ratio = blr_task_ratio(p, phi, sup)
        theta = blr_posterior(phi, sup, log_ratio)[0]
        error = run._errors_cm(r, predict_many(p, theta[None], run.goal_alpha, MCFG))[0]
        nested = np.asarray(nested_misses(p, phi, sup), np.float64)
        ends = executed_ends(run.ds.robots[r], predict_many(p, draws(p, sup, k, args.noise), run.goal_alpha,
                                                            MCFG))
        spread = np.sqrt(np.mean(np.sum((ends - ends.mean(axis=0)) ** 2, axis=-1)))
        widened, alone = region_cover(ends, run.goals, float(np.mean(nested ** 2)) / 3)
        rows.append((error, 100 * float(blr_loo_miss(phi, sup, log_ratio)), 100 * nested.mean(),
                     100 * np.sqrt(np.mean(nested ** 2)), 100 * spread, coverage90(ends, run.goals), widened,
                     alone))
    m = np.mean(np.array(rows, np.float64), axis=0)
    print(f"scenario {args.scenario}, draws' noise {args.noise}, {len(rows)} robot x seed adaptations:")
    print(f"  posterior mean's error {m[0]:.2f} cm; leave-one-out miss {m[1]:.2f} cm, nested {m[2]:.2f} "
          f"(rms {m[3]:.2f}) cm; draws' spread {m[4]:.2f} cm")
    print(f"  coverage of the 90% region: the draws' {100 * m[5]:.1f}%, widened by the nested misses "
          f"{100 * m[6]:.1f}%, the nested misses alone {100 * m[7]:.1f}%")


if __name__ == "__main__":
    main()
