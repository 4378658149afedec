"""Bayesian optimisation on the plant alone: the model-free peer a practitioner would pick.

Each query gives a model-free estimate (5.36) with its overlap-corrected
variance; a fixed-noise ``SingleTaskGP`` on ``log J`` (the fusion GP with
model-free points only) proposes the next theta by maximising BoTorch's
``LogExpectedImprovement`` over a dense grid of ``Theta``, with ``best_f`` the
smallest posterior mean at the queried points (the plug-in for noisy data).
The first query is uniform in ``Theta``; ``theta*`` is the minimiser of the
final posterior mean.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .._validation import check_random_state
from ..costs import ReturnSpec
from ..estimate import model_free_estimate
from ..fusion import FusionGP, GPDesign
from ..plants import BudgetedPlant
from ..policies import Policy

__all__ = ["BOConfig", "BOResult", "bo_on_plant", "next_query"]


@dataclass
class BOConfig:
    design: GPDesign = field(default_factory=lambda: GPDesign(warp="log", prior_mean="high", mf_variance="mean"))
    n_grid: int = 501


@dataclass
class BOResult:
    theta_star: float
    history: list = field(default_factory=list)  # (theta, J_mf, var)
    gp: FusionGP | None = None


def next_query(gp: FusionGP, bounds, n_grid: int = 501) -> float:
    """The theta of ``Theta`` that maximises LogEI (minimisation) under the fitted GP."""
    import torch
    from botorch.acquisition.analytic import LogExpectedImprovement

    model = gp.model_
    with torch.no_grad():
        best = float(model.posterior(model.train_inputs[0]).mean.min())
        acq = LogExpectedImprovement(model, best_f=best, maximize=False)
        x = torch.linspace(0, 1, int(n_grid), dtype=torch.float64).reshape(-1, 1, 1)
        vals = acq(x)
    lo, hi = bounds
    return float(lo + (hi - lo) * x[int(torch.argmax(vals)), 0, 0])


def bo_on_plant(oracle: BudgetedPlant, policy: Policy, spec: ReturnSpec, bounds=(0.0, 0.5),
                config: BOConfig = BOConfig(), random_state=None) -> BOResult:
    """Spend the oracle's budget on BO queries; return ``theta*`` and the history."""
    rng = check_random_state(random_state)
    lo, hi = map(float, bounds)
    hist = []
    gp = None
    theta = rng.uniform(lo, hi)
    while oracle.remaining >= spec.L:
        est = model_free_estimate(oracle.query(policy, theta, spec), spec, theta)
        hist.append((theta, est.mean, est.var_mean if config.design.mf_variance == "mean" else est.var_seed))
        th, j, v = (np.array(c) for c in zip(*hist))
        gp = FusionGP((lo, hi), config.design).fit(th[:, None], j, v)
        theta = next_query(gp, (lo, hi), config.n_grid)
    if gp is None:
        raise ValueError(f"the budget ({oracle.remaining} samples left) does not allow one query of L={spec.L}")
    return BOResult(theta_star=float(gp.theta_star_[0]), history=hist, gp=gp)
