"""The strategies of Sec. 5.3.1: model-based, mixed-k and model-free.

A strategy spends a budget ``N_tot`` as ``N_mb + k L``: an identification
experiment of ``N_mb`` white-noise samples, then ``k`` queries at thetas drawn
uniformly in ``Theta``. The data are turned into model-based points (Monte Carlo
over sampled models on a grid) and model-free points, fused by one GP, and the
minimiser of its posterior mean is the deployed ``theta*``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ._validation import check_random_state
from .costs import ReturnSpec
from .estimate import ModelBasedCost, ModelFreeEstimate, model_based_cost, model_free_estimate
from .fusion import FusionGP, GPDesign
from .plants import BudgetedPlant, LTIPlant
from .policies import Policy, SeedIntegrator
from .sysid import ARX, PolynomialEstimator

__all__ = ["Setting", "SplitData", "collect", "choose_theta", "strategy_names", "split_of"]


@dataclass
class Setting:
    """Everything a strategy needs besides the plant; defaults are the prototype (5.3.1)."""

    n_total: int = 200
    spec: ReturnSpec = field(default_factory=ReturnSpec)
    policy: Policy = field(default_factory=SeedIntegrator)
    bounds: tuple = (0.0, 0.5)
    grid: np.ndarray = field(default_factory=lambda: np.round(np.arange(0.0, 0.51, 0.1), 10))
    n_mc: int = 1000
    estimator: PolynomialEstimator = field(default_factory=lambda: ARX(na=10, nb=10, nk=1, kernel="tc"))
    #: 'exact' adds the expected cost of output noise (variance: the model's simulation
    #: residual) to every sampled model's return; 'none' is the seed's noise-free return.
    #: 'exact' measured better on the prototype (200 runs) and needs a linear policy.
    mb_noise: str = "exact"
    reference: float = 1.0
    input_std: float = 1.0

    def __post_init__(self):
        if self.n_total < 0 or int(self.n_total) != self.n_total:
            raise ValueError(f"n_total={self.n_total} must be a non-negative integer")
        if self.n_mc < 2:
            raise ValueError(f"n_mc={self.n_mc} must be >= 2 to give a sample variance")
        g = np.asarray(self.grid, dtype=float).ravel()
        lo, hi = self.bounds
        if g.size == 0 or np.any(g < lo) or np.any(g > hi):
            raise ValueError(f"the model-based grid must be non-empty and inside Theta = [{lo}, {hi}]")

    @property
    def max_queries(self) -> int:
        return self.n_total // self.spec.L


def strategy_names(setting: Setting) -> list[str]:
    """``model-based``, ``mixed-1`` ... ``mixed-(m-1)``, ``model-free`` for ``m = N_tot // L``."""
    m = setting.max_queries
    return ["model-based"] + [f"mixed-{k}" for k in range(1, m)] + ["model-free"]


def split_of(name: str, setting: Setting) -> tuple[int, int]:
    """``(N_mb, k)`` of a strategy name."""
    m = setting.max_queries
    if name == "model-based":
        k = 0
    elif name == "model-free":
        k = m
    elif name.startswith("mixed-"):
        k = int(name.split("-", 1)[1])
    else:
        raise ValueError(f"unknown strategy {name!r}; choose from {', '.join(strategy_names(setting))}")
    if not 0 <= k <= m:
        raise ValueError(f"{name}: {k} queries of L={setting.spec.L} do not fit a budget of {setting.n_total}")
    n_mb = setting.n_total - k * setting.spec.L if k < m else 0
    return n_mb, k


@dataclass
class SplitData:
    """What one strategy learned from the plant: model-based and model-free points."""

    name: str
    n_mb: int
    mb: ModelBasedCost | None
    mf: list[ModelFreeEstimate]
    estimator: PolynomialEstimator | None = None


def _clone(est: PolynomialEstimator) -> PolynomialEstimator:
    return type(est)(**est.get_params())


def collect(name: str, plant: LTIPlant, setting: Setting, random_state=None) -> SplitData:
    """Spend the budget of strategy ``name`` on ``plant``: identify, sample models, query."""
    rng = check_random_state(random_state)
    n_mb, k = split_of(name, setting)
    oracle = BudgetedPlant(plant, setting.n_total)
    mb = est = None
    if n_mb > 0:
        u = setting.input_std * rng.standard_normal(n_mb)
        y = oracle.identify(u)
        est = _clone(setting.estimator).fit(u, y)
        samples = est.sample(setting.n_mc, random_state=rng)
        mb = model_based_cost(
            samples,
            setting.policy,
            setting.grid,
            setting.spec,
            setting.reference,
            noise=setting.mb_noise,
            noise_variance=est.output_noise_variance_,
        )
    mf = []
    lo, hi = setting.bounds
    for _ in range(k):
        theta = rng.uniform(lo, hi)
        costs = oracle.query(setting.policy, theta, setting.spec, setting.reference)
        mf.append(model_free_estimate(costs, setting.spec, theta))
    return SplitData(name=name, n_mb=n_mb, mb=mb, mf=mf, estimator=est)


def training_points(data: SplitData, design: GPDesign):
    """``(theta, y, var)`` of the fusion GP from a strategy's data."""
    th, y, v = [], [], []
    if data.mb is not None:
        th.append(data.mb.theta[:, 0])
        y.append(data.mb.mean)
        v.append(data.mb.var)
    if data.mf:
        th.append(np.array([m.theta[0] for m in data.mf]))
        y.append(np.array([m.mean for m in data.mf]))
        v.append(np.array([m.var_mean if design.mf_variance == "mean" else m.var_seed for m in data.mf]))
    return np.concatenate(th)[:, None], np.concatenate(y), np.concatenate(v)


def choose_theta(data: SplitData, setting: Setting, design: GPDesign) -> FusionGP:
    """Fit the fusion GP to a strategy's points; its ``theta_star_`` is the deployed theta."""
    theta, y, var = training_points(data, design)
    if design.prior_mean == "model" and data.mb is None:
        design = replace(design, prior_mean="high")  # model-free: no model-based curve to use
    prior = None if data.mb is None else (data.mb.theta[:, 0], data.mb.mean)
    return FusionGP(setting.bounds, design).fit(theta, y, var, prior_points=prior)
