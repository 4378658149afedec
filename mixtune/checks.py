"""Does the plant contradict the model? One place for the model checks and the rule
that rejects a model.

The identification misfit says how well the model reproduces its own data; the
queries then test it three ways: their costs against the sampled models' costs
(:func:`mixtune.surrogates.model_check`), their outputs against the sampled models'
outputs on the same inputs (:func:`mixtune.sysid.simulation_check`) and the gain
error those outputs show (:func:`mixtune.sysid.gain_check`). :class:`ModelChecks`
holds the figures and :attr:`ModelChecks.rejected` is the only rejection rule: the
strategies decide by it and the reports print its verdict.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from enum import StrEnum

import numpy as np
from scipy import stats

from .problem import default_estimator

__all__ = ["CheckBy", "ModelChecks", "MAX_MISFIT", "NOISE_REFERENCE", "misfit_of", "larger_noise", "noise_dof",
           "run_checks", "veto_weight"]

#: A model whose simulation residual beyond the noise exceeds this share of its output's sd
#: does not reproduce its own data: it is rejected before any query, the safe strategy
#: vetoes the safe set by a flexible reference behind it and does not floor the queries'
#: variances with it.
MAX_MISFIT = 0.2

#: The flexible model whose innovation variance is the noise floor of the misfit (its delay
#: ``nk`` that of the problem's estimator).
NOISE_REFERENCE = default_estimator()


def veto_weight(p: float) -> float:
    """How much of its veto over the safe set a model keeps once the plant's data give the
    p-value ``p`` against it: the Sellke-Bayarri-Berger bound on the Bayes factor of the model
    against any alternative, ``B(p) = -e p ln p`` for ``p < 1/e``, else 1 (Sellke, Bayarri and
    Berger, *Calibration of p values for testing precise null hypotheses*, 2001).

    ``B(p)`` is the smallest Bayes factor for the model that the p-value allows over a broad class
    of alternatives: the least credit the data leave the model, so the veto is lifted as fast as
    the evidence against it could justify. ``B(0.05) = 0.41``, ``B(0.01) = 0.13``,
    ``B(1e-3) = 0.019``.
    """
    p = float(p)
    if not p >= 0:
        raise ValueError(f"p={p} must be a probability")
    if p >= np.exp(-1.0):
        return 1.0
    if p <= 0.0:
        return 0.0
    return float(-np.e * p * np.log(p))


class CheckBy(StrEnum):
    """What the queries judge the model by."""

    #: Fisher's combination of the cost, output and gain p-values
    TRAJECTORY = "trajectory"
    #: the cost check alone
    COST = "cost"


@dataclass(frozen=True)
class ModelChecks:
    """What the plant's data say of the model.

    ``misfit``: the identification misfit (:func:`misfit_of`, net of the noise floor);
    ``cost_p``, ``simulation_p``: the cost and output checks' p-values; ``gain`` and
    ``gain_p``: the relative gain error the outputs show and its p-value; ``p``: Fisher's
    combination of the three p-values (they use the same runs, so it errs towards rejecting);
    ``level`` and ``by``: the level the strategy rejects at and what it judges by.
    """

    misfit: float
    cost_p: float
    simulation_p: float
    gain: float
    gain_p: float
    p: float
    level: float = 0.05
    by: CheckBy = CheckBy.TRAJECTORY

    @classmethod
    def combine(cls, misfit: float, cost_p: float, simulation_p: float, gain: float, gain_p: float,
                level: float = 0.05, by: CheckBy = CheckBy.TRAJECTORY) -> "ModelChecks":
        ps = [cost_p, simulation_p, gain_p]
        fisher = -2.0 * float(np.sum(np.log(np.maximum(ps, 1e-300))))
        return cls(float(misfit), float(cost_p), float(simulation_p), float(gain), float(gain_p),
                   float(stats.chi2.sf(fisher, 2 * len(ps))), float(level), CheckBy(by))

    @property
    def rejected(self) -> bool:
        """The rejection rule: the model misses its own data (misfit > :data:`MAX_MISFIT`), or the
        queries contradict it at ``level`` (Fisher's ``p``, or with ``by='cost'`` the cost check's)."""
        p = self.p if self.by == CheckBy.TRAJECTORY else self.cost_p
        return self.misfit > MAX_MISFIT or p < self.level

    @property
    def veto_weight(self) -> float:
        """:func:`veto_weight` of the p-value the rejection rule reads (``p``, or ``cost_p`` with
        ``by='cost'``)."""
        return veto_weight(self.p if self.by == CheckBy.TRAJECTORY else self.cost_p)

    def line(self) -> str:
        """One line on what the plant's queries say of the model."""
        verdict = "contradict" if self.rejected else "agree with"
        return (f"the queries {verdict} the model (p = {self.p:.2g}: costs {self.cost_p:.2g}, "
                f"outputs {self.simulation_p:.2g}, gain {self.gain:+.0%} at {self.gain_p:.2g}; "
                f"misfit {self.misfit:.2f})")

    def to_dict(self) -> dict:
        out = asdict(self)
        out["by"] = str(self.by)
        out["rejected"] = self.rejected
        return out

    @classmethod
    def from_dict(cls, d: dict) -> "ModelChecks":
        return cls(**{k: d[k] for k in ("misfit", "cost_p", "simulation_p", "gain", "gain_p", "p")},
                   level=d.get("level", 0.05), by=CheckBy(d.get("by", "trajectory")))


def misfit_of(est, records, noise_variance: float = 0.0) -> float:
    """Simulation residual sd of a fitted estimator over the output sd of its identification
    records (0 for constant outputs); with ``noise_variance``, of the residual beyond it."""
    vy = float(np.var(np.concatenate([r.y for r in records])))
    excess = max(est.output_noise_variance_ - noise_variance, 0.0)
    return float(np.sqrt(excess / vy)) if vy > 0 else 0.0


def larger_noise(est) -> float:
    """The larger of an estimator's two noise estimates: its simulation residual (over the
    residual degrees of freedom, ``unbiased_output_noise_variance_``) and its innovation variance."""
    return max(est.unbiased_output_noise_variance_, est.noise_variance_)


def run_checks(samples, records, noise_variance: float, misfit: float, cost_p: float, level: float = 0.05,
               by: CheckBy = CheckBy.TRAJECTORY, correlation=None, noise_dof: float | None = None) -> ModelChecks:
    """Simulate the sampled models once on the query records (``(u received, y)`` pairs) for the
    output and the gain checks, and combine them with the cost check's ``cost_p`` (``correlation``
    and ``noise_dof``: the output noise's correlation and its estimate's degrees of freedom, see
    :func:`mixtune.sysid.simulation_check`)."""
    from .sysid.validation import chi_square_of, gain_of, predictive

    pred = list(predictive(samples, records, noise_variance, correlation))
    gain, _, gain_p = gain_of(pred)
    return ModelChecks.combine(misfit, cost_p, chi_square_of(pred, noise_dof)[2], gain, gain_p, level, by)


def noise_dof(est) -> float:
    """The degrees of freedom of a fitted estimator's noise estimate: its samples less the fit's
    effective parameters (at least 1)."""
    return max(float(est.n_samples_) - float(est.effective_parameters_), 1.0)
