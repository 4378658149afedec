"""Model validation on new data: do records taken later contradict the identified model?"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy import stats

from .._validation import check_io
from ..errors import MixtuneError
from ._polynomial import ModelSamples

__all__ = ["gain_check", "simulation_check"]


def simulation_check(samples: ModelSamples, records, noise_variance: float,
                     correlation=None, noise_dof: float | None = None) -> tuple[float, int, float]:
    """Posterior predictive check of input/output records, each run from rest: ``(d2, n, p)``.

    For each record ``(u, y)`` every sampled model simulates ``u`` from rest;
    ``r = y - mean`` of those outputs and ``S`` = their covariance plus
    ``noise_variance * I`` (the output noise; use the estimator's
    ``output_noise_variance_``, the simulation residual of its own data); with
    ``correlation`` (a function of a record's length ``n`` giving the noise's ``n x n``
    correlation matrix), ``noise_variance`` times that matrix instead of the identity:
    coloured noise.
    ``d2 = sum r' S^-1 r`` over the records; if the plant were one of the sampled
    models with white output noise of that variance, ``d2`` would be
    ``chi2(n)`` with ``n`` the number of samples, and ``p`` is its upper tail.

    ``noise_dof``: the degrees of freedom of ``noise_variance`` where it is an estimate (the
    identification's residual, ``n_samples_ - effective_parameters_``): the plant's noise is then
    ``rho`` times it, ``rho = noise_dof / W`` with ``W`` chi-square on ``noise_dof`` degrees of
    freedom, and ``p`` is the tail averaged over ``rho`` (:func:`chi_square_of`). Without the
    models' spread that is the ``F(n, noise_dof)`` test of ``d2 / n``; a short identification
    record otherwise fails a right model whenever its noise estimate came out low.

    Closed-loop records are fine: the simulation residual ``y - G u`` of the
    true ``G`` is the output noise whatever made ``u``. A change of the plant
    after identification (a drifted gain, a saturating actuator) shows in these
    residuals long before it shows in a cost, which one noisy run estimates to
    a few per cent.
    """
    return chi_square_of(list(predictive(samples, records, noise_variance, correlation)), noise_dof)


#: Quantiles of the noise estimate's chi-square over which :func:`chi_square_of` averages its tail.
NOISE_QUADRATURE = 64


def chi_square_of(parts, noise_dof: float | None = None) -> tuple[float, int, float]:
    """:func:`simulation_check` from the records' :class:`Predictive` parts (:func:`predictive`).

    With ``noise_dof``: when the plant's noise is ``rho`` times the one in ``S = C + N``, the
    residual's covariance is ``S + (rho - 1) N``, and ``d2 = sum_k lambda_k z_k^2`` with ``lambda_k
    = 1 + (rho - 1) mu_k``, ``mu_k`` the eigenvalues of ``S^-1 N`` (the noise's share of each
    direction). Its tail at each of :data:`NOISE_QUADRATURE` quantiles of ``rho = noise_dof / W``
    is Satterthwaite's (a scaled chi-square with the same mean and variance), and ``p`` their mean."""
    from scipy.linalg import eigh

    d2, n, mus = 0.0, 0, []
    for part in parts:
        d2 += float(part.residual @ np.linalg.solve(part.cov, part.residual))
        n += part.residual.size
        if noise_dof is not None:
            mus.append(np.clip(eigh(part.noise_cov, part.cov, eigvals_only=True), 0.0, 1.0))
    if n == 0:
        return 0.0, 0, 1.0
    if noise_dof is None:
        return d2, n, float(stats.chi2.sf(d2, n))
    if not noise_dof > 0:
        raise MixtuneError(f"noise_dof={noise_dof} must be positive (the noise estimate's degrees of freedom)")
    mu = np.concatenate(mus)
    w = stats.chi2.ppf((np.arange(NOISE_QUADRATURE) + 0.5) / NOISE_QUADRATURE, noise_dof)
    lam = 1.0 + (noise_dof / w[:, None] - 1.0) * mu[None, :]
    s1, s2 = lam.sum(axis=1), (lam**2).sum(axis=1)
    return d2, n, float(np.mean(stats.chi2.sf(d2 * s1 / s2, s1**2 / s2)))


def gain_check(samples: ModelSamples, records, noise_variance: float,
               correlation=None) -> tuple[float, float, float]:
    """Does the plant's gain differ from the models'? ``(g, z, p)`` for records run from rest.

    The score test of :func:`simulation_check`'s predictive distribution against one
    alternative, the plant is ``(1 + g)`` times the models' mean: with ``m`` the models'
    mean output on a record's input, ``r`` the measured output minus ``m`` and ``S`` as
    there, ``g = sum m' S^-1 r / sum m' S^-1 m`` (the generalised least-squares estimate
    of the relative gain error), ``z = g sqrt(sum m' S^-1 m)`` is standard normal when
    the plant is one of the sampled models, and ``p`` is its two-sided tail (``correlation``:
    as in :func:`simulation_check`).

    The whole record speaks through one number, so a gain change that the chi-square of
    every sample dilutes over ``n`` degrees of freedom (and a noise variance a little off
    inflates) stands out: a 30 % larger gain after a 50-sample identification is seen
    in 39 of 40 runs of one query, where :func:`simulation_check` sees it in 17. A
    closed-loop input is fine: ``m`` at time ``t`` depends on the noise before ``t`` only.
    """
    return gain_of(list(predictive(samples, records, noise_variance, correlation)))


def gain_of(parts) -> tuple[float, float, float]:
    """:func:`gain_check` from the records' ``(residual, mean, covariance)`` (:func:`predictive`)."""
    num, den, n = 0.0, 0.0, 0
    for r, m, S, _ in parts:
        w = np.linalg.solve(S, m)
        num += float(w @ r)
        den += float(w @ m)
        n += r.size
    if n == 0 or den <= 0:
        return 0.0, 0.0, 1.0
    g = num / den
    z = g * np.sqrt(den)
    return float(g), float(z), float(2.0 * stats.norm.sf(abs(z)))


class Predictive(NamedTuple):
    """A record against the sampled models: ``residual`` (the output minus the models' mean
    output), that ``mean``, the predictive covariance ``cov`` (the models' spread plus the
    noise's) and the noise's covariance ``noise_cov``."""

    residual: np.ndarray
    mean: np.ndarray
    cov: np.ndarray
    noise_cov: np.ndarray


def predictive(samples: ModelSamples, records, noise_variance: float, correlation=None):
    """Each record's :class:`Predictive`: the noise's covariance is ``noise_variance * I``, or with
    ``correlation`` that times ``correlation(n)`` for a record of ``n`` samples."""
    if not np.isfinite(noise_variance) or noise_variance <= 0:
        raise MixtuneError(f"noise_variance={noise_variance} must be a positive number (the output noise variance)")
    if len(samples) < 2:
        raise MixtuneError("the check needs at least 2 sampled models to estimate their spread")
    for u, y in records:
        u, y = check_io(u, y)
        sims = samples.simulate(u)
        sims = sims[np.all(np.isfinite(sims), axis=1)]
        if sims.shape[0] < 2:
            raise MixtuneError("fewer than 2 sampled models give finite outputs on this record")
        m = sims.mean(axis=0)
        R = np.eye(y.size) if correlation is None else np.asarray(correlation(y.size), dtype=float)
        if R.shape != (y.size, y.size):
            raise MixtuneError(f"correlation({y.size}) has shape {R.shape}; it must be {y.size} x {y.size}")
        N = float(noise_variance) * R
        yield Predictive(y - m, m, np.atleast_2d(np.cov(sims, rowvar=False)) + N, N)
