"""Statistics of reaching errors: 95% confidence intervals and the calibration of predictive regions. The errors
themselves are :mod:`armfleet.rollout`'s (re-exported here)."""

from __future__ import annotations

import functools
import math

import numpy as np

from armfleet.rollout import executed_ends, reaching_errors


def mean_ci95(values) -> tuple[float, float, float]:
    """Mean and the 95% confidence interval of the mean (Student's t) of ``values``; a single value (MAML's one
    solution, an oracle) has an interval of zero width."""
    x = np.asarray(values, dtype=np.float64).ravel()
    m = float(x.mean())
    if x.size < 2 or np.all(x == x[0]):
        return m, m, m
    from scipy import stats  # here, not at the top: scipy.stats takes about a second to import, which every
    # `armfleet` command paid, --help included (measured: 1.1 of the CLI's 4.5 s import on a 2-core machine)

    t = float(stats.t.ppf(0.975, x.size - 1))
    half = t * float(x.std(ddof=1)) / math.sqrt(x.size)
    return m, m - half, m + half


@functools.cache
def chi2_3_90() -> float:
    """The chi-square quantile of 3 degrees of freedom at 0.9: the 90% region of a 3-D Gaussian."""
    from scipy import stats

    return float(stats.chi2.ppf(0.9, 3))


def coverage90(ends, goals, noise: float = 0.0) -> float | None:
    """Share of the goals that lie inside the method's 90% predictive region of where its tool ends.

    ``ends`` (S, G, 3): the executed end positions of S sampled policies for goals (G, 3). The region for goal g
    is the 90% ellipsoid of the Gaussian fitted to the S end positions (mean, sample covariance):
    (g - mu)^T Sigma^-1 (g - mu) <= chi2_3(0.9). A calibrated method covers about 90% of the goals; one whose
    samples agree with each other but miss covers few. None for fewer than 4 samples (one solution, no spread).
    ``noise`` (m^2): the variance per coordinate that the method predicts beyond its samples' spread
    (:func:`armfleet.meta.methods.end_noise`), added to Sigma as noise I.
    """
    ends = np.asarray(ends, dtype=np.float64)
    if ends.shape[0] < 4:
        return None
    mu = ends.mean(axis=0)
    d = ends - mu
    cov = np.einsum("sgi,sgj->gij", d, d) / (ends.shape[0] - 1) + (float(noise) + 1e-12) * np.eye(3)
    e = np.asarray(goals, dtype=np.float64) - mu
    m2 = np.einsum("gi,gij,gj->g", e, np.linalg.inv(cov), e)
    return float(np.mean(m2 <= chi2_3_90()))


__all__ = ["chi2_3_90", "coverage90", "executed_ends", "mean_ci95", "reaching_errors"]
