"""Input saturation: does a clipped input explain the data better than the linear model?"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .._validation import check_io
from ..errors import MixtuneError
from .base import clone

__all__ = ["SaturationSearch", "find_input_saturation"]

#: quantiles of each side of the input (its positive and its negative values) tried as that side's limit
QUANTILES = tuple(np.round(np.linspace(0.3, 0.98, 18), 3))


@dataclass(frozen=True)
class SaturationSearch:
    """What :func:`find_input_saturation` found: ``limits`` (``(low, high)``; an infinite side
    does not clip) or ``None`` when the linear model is kept, and the evidence:
    ``log_evidence_gain``, the best clipped model's log marginal likelihood minus the linear
    model's, and every ``(low, high, log marginal likelihood)`` tried; ``estimator``: the
    estimator fitted behind ``limits`` (the linear fit when they are ``None``)."""

    limits: tuple[float, float] | None
    log_evidence_gain: float
    tried: list = field(default_factory=list)
    estimator: object = None


def _fixed(hyperparameters: dict):
    """An estimator's learned ``hyperparameters_`` as its ``hyperparameters`` argument: one
    dict per block for ARX's ``a_``/``b_`` keys, the dict itself for a single block."""
    if all("_" in k for k in hyperparameters):
        blocks = {}
        for key, value in hyperparameters.items():
            block, name = key.split("_", 1)
            blocks.setdefault(block, {})[name] = value
        return list(blocks.values())
    return dict(hyperparameters)


def _fit(estimator, records, low, high, **params):
    return clone(estimator, **params).fit([np.clip(u, low, high) for u, _ in records], [y for _, y in records])


def find_input_saturation(estimator, u, y, *, threshold: float = 3.0, quantiles=QUANTILES) -> SaturationSearch:
    """Search for actuator limits ``clip(u, low, high)`` in front of an LTI model.

    The same data ``y`` are explained by the estimator fitted on ``u`` and on clipped
    inputs; since ``y`` is the same, the log marginal likelihoods compare the two
    structures directly (the linear model is the clip at infinity, nested in the search).
    Each side's limit is open or one of ``quantiles`` of that side of the input; every pair
    is scored at the kernel hyperparameters of the current fit (one linear solve each: 361
    pairs at the default, about 0.3 s for 100 samples of ARX(10,10)), then the
    hyperparameters are refitted behind the best pair and the scan is repeated once (a
    coordinate-wise scan can stop short of the best pair: on the saturation case, in 3 of 4
    misplaced searches examined, a pair it had not reached scored higher). The result is
    kept when its log marginal likelihood exceeds the linear model's by ``threshold`` nats
    (a Bayes factor of about 20 at the default), else the linear model stands.

    ``u`` and ``y`` are one record or lists of records, each run from rest. The estimator
    needs ``log_marginal_likelihood_`` (a kernel-based FIR/ARX).
    """
    records = list(zip(u, y)) if isinstance(u, (list, tuple)) else [(u, y)]
    records = [check_io(ui, yi) for ui, yi in records]
    if not records:
        raise MixtuneError("find_input_saturation needs at least one record")
    if threshold < 0:
        raise MixtuneError(f"threshold={threshold} must be >= 0 (nats of log marginal likelihood)")
    linear = _fit(estimator, records, -np.inf, np.inf)
    if linear.log_marginal_likelihood_ is None:
        raise MixtuneError(f"{type(estimator).__name__} has no marginal likelihood; use a kernel-based FIR or ARX "
                           "(kernel='tc', 'dc' or 'di') to search for input limits")
    base = linear.log_marginal_likelihood_
    allu = np.concatenate([r[0] for r in records])
    levels = {"high": np.unique(np.quantile(allu[allu > 0], quantiles)) if np.sum(allu > 0) > 1 else [],
              "low": -np.unique(np.quantile(-allu[allu < 0], quantiles)) if np.sum(allu < 0) > 1 else []}
    # each side: open (no clip) or one of its quantiles
    lows, highs = [-np.inf, *map(float, levels["low"])], [np.inf, *map(float, levels["high"])]
    tried = []
    limits = (-np.inf, np.inf)
    fitted = linear
    for _ in range(2):  # every pair at the current fit's hyperparameters, then refit them behind the best
        hp = _fixed(fitted.hyperparameters_)
        scores = {}
        for low in lows:
            for high in highs:
                lml = _fit(estimator, records, low, high, hyperparameters=hp).log_marginal_likelihood_
                scores[(low, high)] = lml
                tried.append((low, high, lml))
        best = max(scores, key=scores.get)
        if best == limits:
            break
        limits = best
        if not (np.isfinite(limits[0]) or np.isfinite(limits[1])):
            break  # no clip beats the linear model
        fitted = _fit(estimator, records, *limits)
    gain = float(fitted.log_marginal_likelihood_ - base)
    if gain > threshold:
        return SaturationSearch(limits, gain, tried, fitted)
    return SaturationSearch(None, gain, tried, linear)
