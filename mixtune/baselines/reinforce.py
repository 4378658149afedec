"""REINFORCE (Algorithm 2, Eqs. (4.13)-(4.16)) over the policy parameter.

A Gaussian search distribution ``theta ~ N(mu, exp(log_std)^2)``; each
iteration draws one theta, runs one query of the plant, and steps ``(mu,
log_std)`` along the score-function ("log-likelihood trick") gradient of the
expected cost with a running-mean baseline. The return fed to the gradient is
``log J`` by default: the prototype's costs span 8 to 4e5 across ``Theta`` and a
raw-cost step would be dominated by one unstable query.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validation import check_random_state
from ..estimate import model_free_estimate
from ..plants import BudgetedPlant
from ..problem import TuningProblem
from .base import TuneResult
from ..errors import MixtuneError

__all__ = ["ReinforceConfig", "score_function_gradient", "reinforce"]


def score_function_gradient(theta, returns, mu, log_std, baseline=0.0):
    """Estimate of ``d E[R] / d(mu, log_std)`` from samples, Eq. (4.13)-(4.14).

    ``theta`` and ``returns`` are arrays of samples ``theta_k ~ N(mu, s^2)`` and
    their returns ``R_k``; each sample contributes ``(R_k - b) grad log p(theta_k)``
    with ``d/d mu log p = (theta - mu)/s^2`` and ``d/d log_std log p = (theta - mu)^2/s^2 - 1``.
    Returns ``(g_mu, g_log_std)`` averaged over the samples.
    """
    theta = np.asarray(theta, dtype=float)
    adv = np.asarray(returns, dtype=float) - baseline
    s2 = np.exp(2.0 * log_std)
    z = theta - mu
    return float(np.mean(adv * z / s2)), float(np.mean(adv * (z**2 / s2 - 1.0)))


@dataclass
class ReinforceConfig:
    """Hyperparameters (CleanRL style)."""

    mu0: float | None = None  # default: the middle of Theta
    std0: float | None = None  # default: a quarter of the width of Theta
    lr_mu: float = 0.5
    lr_log_std: float = 0.2
    baseline_decay: float = 0.7
    log_return: bool = True
    min_std_frac: float = 0.01


def reinforce(oracle: BudgetedPlant, problem: TuningProblem, config: ReinforceConfig | None = None,
              random_state=None) -> TuneResult:
    """Spend the oracle's whole budget on REINFORCE queries; ``theta*`` is the final mean.

    ``history``: ``(theta queried, J_mf, mu after the step, std after the step)`` per query.
    """
    config = ReinforceConfig() if config is None else config
    rng = check_random_state(random_state)
    policy, spec = problem.policy, problem.spec
    if problem.box.shape[0] != 1:
        raise MixtuneError("this REINFORCE searches a scalar theta; use a policy with one parameter")
    lo, hi = map(float, problem.box[0])
    width = hi - lo
    mu = 0.5 * (lo + hi) if config.mu0 is None else float(config.mu0)
    log_std = np.log(0.25 * width if config.std0 is None else float(config.std0))
    min_log_std = np.log(config.min_std_frac * width)
    baseline = None
    hist = []
    while oracle.remaining >= spec.L:
        theta = float(np.clip(mu + np.exp(log_std) * rng.standard_normal(), lo, hi))
        j = model_free_estimate(oracle.query(policy, theta, spec, problem.reference), spec, theta).mean
        ret = np.log(j) if config.log_return else j
        if baseline is None:
            baseline = ret  # the first query only sets the baseline
        else:
            g_mu, g_ls = score_function_gradient([theta], [ret], mu, log_std, baseline)
            # descend the expected cost along the natural gradient (Fisher: 1/s^2 for mu, 2 for log_std)
            mu = float(np.clip(mu - config.lr_mu * np.exp(2 * log_std) * g_mu, lo, hi))
            log_std = max(log_std - config.lr_log_std * g_ls / 2.0, min_log_std)
            baseline = config.baseline_decay * baseline + (1 - config.baseline_decay) * ret
        hist.append((theta, j, mu, float(np.exp(log_std))))
    return TuneResult(theta_star=np.array([mu]), history=hist)
