"""Bayesian optimisation on the plant alone: the model-free peer a practitioner would pick.

A thin tuner over the sequential :class:`~mixtune.strategies.BOPlant` strategy,
run through the study engine: each query gives a model-free estimate (5.36)
with its overlap-corrected variance; a fixed-noise ``SingleTaskGP`` on ``log J``
proposes the next theta by LogEI; ``theta*`` is the minimiser of the final
posterior mean.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from .._validation import check_random_state
from ..fusion import GPDesign
from ..plants import BudgetedPlant
from ..problem import TuningProblem
from ..strategies import DEFAULT_DESIGN, BOPlant
from .base import TuneResult
from ..errors import MixtuneError

__all__ = ["BOConfig", "bo_on_plant"]


@dataclass(frozen=True)
class BOConfig:
    design: GPDesign = field(default_factory=lambda: DEFAULT_DESIGN)
    n_grid: int = 501


def bo_on_plant(oracle: BudgetedPlant, problem: TuningProblem, config: BOConfig | None = None,
                random_state=None) -> TuneResult:
    """Spend the oracle's budget on BO queries; ``history``: ``(theta, J_mf, var)`` per query."""
    from ..study import Study

    config = BOConfig() if config is None else config
    if oracle.remaining < problem.spec.L:
        raise MixtuneError(f"the budget ({oracle.remaining} samples left) does not allow one query of L={problem.spec.L}")
    seed = np.random.SeedSequence(int(check_random_state(random_state).integers(2**63)))
    strategy = BOPlant(replace(problem, n_total=oracle.remaining), config.design, seed, config.n_grid)
    with Study.simulated(strategy) as study:
        rec = study.optimize(oracle, progress=False)
        mf = strategy.model_free(study.history())
    var = lambda e: e.var_mean if config.design.mf_variance == "mean" else e.var_thesis
    return TuneResult(theta_star=rec.theta_star, history=[(float(e.theta[0]), e.mean, var(e)) for e in mf],
                      extra={"gp": rec.surrogate})
