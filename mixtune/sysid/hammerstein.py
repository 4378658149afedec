"""Static input nonlinearities: does a clipped, dead-zoned or cubic input explain the data
better than the linear model?"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .._validation import check_io
from ..errors import MixtuneError
from .base import clone

__all__ = ["ActuatorSearch", "SaturationSearch", "find_input_nonlinearity", "find_input_saturation", "nonlinearity_p"]

#: quantiles of each side of the input (its positive and its negative values) tried as that side's limit
QUANTILES = tuple(np.round(np.linspace(0.3, 0.98, 18), 3))
#: quantiles of the input's magnitude tried as a dead zone's width
DEAD_ZONE_QUANTILES = tuple(np.round(np.linspace(0.02, 0.6, 25), 3))
#: past inputs whose square and cube :func:`nonlinearity_p` tests the residual against
NONLINEARITY_LAGS = 5
#: ``a`` times the input's mean square tried as a cubic's ``a`` (``u + a u^3``): from a cubic term
#: that adds 3 % of the input's power at its rms to one that adds thrice as much as the linear term
CUBIC_STRENGTHS = tuple(np.round(np.geomspace(0.03, 3.0, 25), 4))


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


def _as_records(u, y, who: str) -> list[tuple[np.ndarray, np.ndarray]]:
    """``(u, y)`` pairs, validated, of one record or of lists of records."""
    records = list(zip(u, y)) if isinstance(u, (list, tuple)) else [(u, y)]
    records = [check_io(ui, yi) for ui, yi in records]
    if not records:
        raise MixtuneError(f"{who} needs at least one record")
    return records


def _linear_fit(estimator, records):
    """The estimator fitted to the records as they are, which must have a marginal likelihood."""
    linear = _fit(estimator, records, -np.inf, np.inf)
    if linear.log_marginal_likelihood_ is None:
        raise MixtuneError(f"{type(estimator).__name__} has no marginal likelihood; use a kernel-based FIR or ARX "
                           "(kernel='tc', 'dc' or 'di') to search for input limits")
    return linear


def _check_threshold(threshold: float) -> None:
    if threshold < 0:
        raise MixtuneError(f"threshold={threshold} must be >= 0 (nats of log marginal likelihood)")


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
    records = _as_records(u, y, "find_input_saturation")
    _check_threshold(threshold)
    return _saturation_scan(estimator, records, _linear_fit(estimator, records), threshold, quantiles)


def _saturation_scan(estimator, records, linear, threshold: float, quantiles=QUANTILES) -> SaturationSearch:
    """:func:`find_input_saturation` on validated records, ``linear`` their linear fit."""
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


@dataclass(frozen=True)
class ActuatorSearch:
    """What :func:`find_input_nonlinearity` found: ``actuator`` (a
    :class:`~mixtune.plants.Saturation`, :class:`~mixtune.plants.DeadZone` or
    :class:`~mixtune.plants.Cubic`), or ``None`` when the linear model is kept; the evidence:
    ``log_evidence_gain``, the best shape's log marginal likelihood minus the linear model's,
    and each shape's best ``(actuator, log marginal likelihood)`` in ``tried``; ``estimator``:
    the estimator fitted behind ``actuator`` (the linear fit when it is ``None``)."""

    actuator: object | None
    log_evidence_gain: float
    tried: dict = field(default_factory=dict)
    estimator: object = None

    @property
    def limits(self) -> tuple[float, float] | None:
        """``(low, high)`` when a saturation was found, else ``None``."""
        from ..plants import Saturation

        return (self.actuator.low, self.actuator.high) if isinstance(self.actuator, Saturation) else None

    def kept(self) -> np.ndarray:
        """What another process needs to take this search's result without searching again, as
        one array: ``[log_evidence_gain, shape, p1, p2]`` (shape 0: none, 1: limits ``(low,
        high)``, 2: a dead zone ``(width, nan)``, 3: a cubic ``(a, nan)``)."""
        from ..plants import Cubic, DeadZone, Saturation

        a = self.actuator
        if isinstance(a, Saturation):
            shape, params = 1, (a.low, a.high)
        elif isinstance(a, DeadZone):
            shape, params = 2, (a.width, np.nan)
        elif isinstance(a, Cubic):
            shape, params = 3, (a.a, np.nan)
        else:
            shape, params = 0, (np.nan, np.nan)
        return np.array([self.log_evidence_gain, shape, *params], dtype=float)

    @staticmethod
    def from_kept(kept, estimator, records, linear=None) -> "ActuatorSearch | None":
        """The search :meth:`kept` describes, its estimator ``estimator`` (unfitted) refitted to
        ``records`` (``(u, y)`` pairs) behind the actuator found, as the search fitted it (``linear``:
        the linear fit already made, taken when none was found); ``None`` for an array that is not
        one :meth:`kept` wrote."""
        from ..plants import Cubic, DeadZone, Saturation

        kept = np.ravel(np.asarray(kept, dtype=float))
        if kept.size != 4 or not np.isfinite(kept[0]) or kept[1] not in (0, 1, 2, 3):
            return None
        gain, shape, p1, p2 = kept
        try:
            actuator = {0: lambda: None, 1: lambda: Saturation(p1, p2), 2: lambda: DeadZone(float(p1)),
                        3: lambda: Cubic(float(p1))}[int(shape)]()
        except MixtuneError:
            return None
        if actuator is None:
            if linear is None:
                linear = clone(estimator).fit([u for u, _ in records], [y for _, y in records])
            return ActuatorSearch(None, float(gain), {}, linear)
        if shape > 1 and not (np.isfinite(p1) and p1 > 0):
            return None
        fitted = clone(estimator).fit([actuator(np.asarray(u, dtype=float)) for u, _ in records],
                                      [y for _, y in records])
        return ActuatorSearch(actuator, float(gain), {}, fitted)


def _scan(estimator, records, make, grid, fitted, refine: bool = False):
    """The best parameter of the shape ``make(p)`` on ``grid`` (ascending) for ``records``, each
    scored at ``fitted``'s kernel hyperparameters; with ``refine``, the maximum between the best
    point's neighbours by a bounded scalar search (in ``log p``). ``(actuator, its estimator
    refitted)``."""
    from scipy import optimize

    hp = _fixed(fitted.hyperparameters_)

    def lml(p):
        f = make(p)
        return clone(estimator, hyperparameters=hp).fit([f(u) for u, _ in records],
                                                        [y for _, y in records]).log_marginal_likelihood_

    scores = np.array([lml(p) for p in grid])
    i = int(np.nanargmax(scores))
    best = float(grid[i])
    if refine and len(grid) > 2:
        lo, hi = np.log(grid[max(i - 1, 0)]), np.log(grid[min(i + 1, len(grid) - 1)])
        found = optimize.minimize_scalar(lambda t: -lml(float(np.exp(t))), bounds=(lo, hi), method="bounded",
                                         options={"xatol": 1e-3})
        if found.success and -found.fun > scores[i]:
            best = float(np.exp(found.x))
    f = make(best)
    return f, clone(estimator).fit([f(u) for u, _ in records], [y for _, y in records])


def find_input_nonlinearity(estimator, u, y, *, threshold: float = 3.0) -> ActuatorSearch:
    """Search for a static input nonlinearity in front of an LTI model: actuator limits
    (:func:`find_input_saturation`), a dead zone ``sign(u) max(|u| - w, 0)`` or a cubic
    ``u + a u^3`` (a gain that grows with the input).

    As for the limits, the same data ``y`` are explained by the estimator fitted behind each
    shape, so the log marginal likelihoods compare the shapes directly; the linear model is each
    one's limit (no clip, ``w = 0``, ``a = 0``), and the LTI part's gain absorbs a scale of the
    input. A dead zone's width is tried at :data:`DEAD_ZONE_QUANTILES` of ``|u|``, a cubic's ``a``
    at :data:`CUBIC_STRENGTHS` over the input's mean square; each shape is scanned at the linear
    fit's kernel hyperparameters, refitted behind its best parameter and scanned once more, its
    maximum refined between the grid's neighbours of the best point. The best shape is kept when its log marginal likelihood exceeds the linear model's by
    ``threshold`` nats, else the linear model stands.

    ``u`` and ``y`` are one record or lists of records, each run from rest; the estimator needs
    ``log_marginal_likelihood_`` (a kernel-based FIR/ARX).
    """
    from ..plants import Cubic, DeadZone, Saturation

    records = _as_records(u, y, "find_input_nonlinearity")
    _check_threshold(threshold)
    linear = _linear_fit(estimator, records)
    saturation = _saturation_scan(estimator, records, linear, 0.0)
    base = linear.log_marginal_likelihood_
    allu = np.concatenate([r[0] for r in records])
    widths = np.unique(np.quantile(np.abs(allu), DEAD_ZONE_QUANTILES))
    power = float(np.mean(allu**2))
    families = {"dead-zone": (DeadZone, widths[widths > 0]),
                "cubic": (Cubic, np.array(CUBIC_STRENGTHS) / power if power > 0 else np.array([]))}
    tried = {}
    if saturation.limits is not None:
        tried["saturation"] = (Saturation(*saturation.limits), base + saturation.log_evidence_gain,
                               saturation.estimator)
    for name, (make, grid) in families.items():
        if not grid.size:
            continue
        best, fitted = _scan(estimator, records, make, grid, linear)
        best, fitted = _scan(estimator, records, make, grid, fitted, refine=True)
        tried[name] = (best, float(fitted.log_marginal_likelihood_), fitted)
    if not tried:
        return ActuatorSearch(None, 0.0, {}, linear)
    name = max(tried, key=lambda k: tried[k][1])
    actuator, lml, fitted = tried[name]
    gain = float(lml - base)
    summary = {k: (v[0], float(v[1])) for k, v in tried.items()}
    if gain > threshold:
        return ActuatorSearch(actuator, gain, summary, fitted)
    return ActuatorSearch(None, gain, summary, linear)


def _lagged(x: np.ndarray, lags: int) -> np.ndarray:
    """``[x_{t-1}, ..., x_{t-lags}]`` of a record from rest (zero before its start)."""
    out = np.zeros((x.size, lags))
    for k in range(1, lags + 1):
        out[k:, k - 1] = x[:-k]
    return out


def nonlinearity_p(fitted, u, y, *, lags: int = NONLINEARITY_LAGS) -> float:
    """The p-value of an F test that a fitted linear model's simulation residual does not depend
    on the squares and cubes of the last ``lags`` inputs (a RESET-type test, Ramsey 1969).

    Behind a static nonlinearity ``f`` the residual holds the plant's response to ``f(u)`` less its
    best linear part, a function of past inputs that their squares (an asymmetric ``f``) and cubes
    (an odd one: limits, a dead zone, a cubic) pick up; the linear lags and a constant are in both
    regressions, so that the linear fit's own estimation error is not taken for it. One least
    squares: the cheap test in front of :func:`find_input_nonlinearity`, which fits hundreds of
    models. Noise that is coloured makes the test reject more often than its level, which only
    costs a search. ``u`` and ``y`` are one record or lists of records, each run from rest; 1.0
    when the records are too short for the regressions."""
    from scipy import stats

    records = _as_records(u, y, "nonlinearity_p")
    base, extra, res = [], [], []
    for ui, yi in records:
        scale = float(np.sqrt(np.mean(ui**2))) or 1.0
        v = ui / scale
        base.append(np.column_stack([np.ones(v.size), _lagged(v, lags)]))
        extra.append(np.column_stack([_lagged(v**2, lags), _lagged(v**3, lags)]))
        res.append(yi - fitted.simulate(ui))
    x0, z, r = np.concatenate(base), np.concatenate(extra), np.concatenate(res)
    x1 = np.column_stack([x0, z])
    n, k0, k1 = r.size, x0.shape[1], x1.shape[1]
    if n <= k1 + 1:
        return 1.0
    rss = [float(np.sum((r - x @ np.linalg.lstsq(x, r, rcond=None)[0]) ** 2)) for x in (x0, x1)]
    if rss[1] <= 0.0:
        return 0.0 if rss[0] > 0.0 else 1.0
    f = ((rss[0] - rss[1]) / (k1 - k0)) / (rss[1] / (n - k1))
    return float(stats.f.sf(f, k1 - k0, n - k1))
