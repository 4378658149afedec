"""Model validation on new data: do records taken later contradict the identified model?"""

from __future__ import annotations

import numpy as np
from scipy import stats

from .._validation import check_io
from ..errors import MixtuneError
from ._polynomial import ModelSamples

__all__ = ["simulation_check"]


def simulation_check(samples: ModelSamples, records, noise_variance: float) -> tuple[float, int, float]:
    """Posterior predictive check of input/output records, each run from rest: ``(d2, n, p)``.

    For each record ``(u, y)`` every sampled model simulates ``u`` from rest;
    ``r = y - mean`` of those outputs and ``S`` = their covariance plus
    ``noise_variance * I`` (the output noise; use the estimator's
    ``output_noise_variance_``, the simulation residual of its own data).
    ``d2 = sum r' S^-1 r`` over the records; if the plant were one of the sampled
    models with white output noise of that variance, ``d2`` would be
    ``chi2(n)`` with ``n`` the number of samples, and ``p`` is its upper tail.

    Closed-loop records are fine: the simulation residual ``y - G u`` of the
    true ``G`` is the output noise whatever made ``u``. A change of the plant
    after identification (a drifted gain, a saturating actuator) shows in these
    residuals long before it shows in a cost, which one noisy run estimates to
    a few per cent.
    """
    if not np.isfinite(noise_variance) or noise_variance <= 0:
        raise MixtuneError(f"noise_variance={noise_variance} must be a positive number (the output noise variance)")
    if len(samples) < 2:
        raise MixtuneError("simulation_check needs at least 2 sampled models to estimate their spread")
    d2, n = 0.0, 0
    for u, y in records:
        u, y = check_io(u, y)
        sims = samples.simulate(u)
        ok = np.all(np.isfinite(sims), axis=1)
        sims = sims[ok]
        if sims.shape[0] < 2:
            raise MixtuneError("fewer than 2 sampled models give finite outputs on this record")
        r = y - sims.mean(axis=0)
        S = np.atleast_2d(np.cov(sims, rowvar=False)) + float(noise_variance) * np.eye(y.size)
        d2 += float(r @ np.linalg.solve(S, r))
        n += y.size
    if n == 0:
        return 0.0, 0, 1.0
    return d2, n, float(stats.chi2.sf(d2, n))
