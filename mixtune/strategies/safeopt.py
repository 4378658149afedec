"""SafeOpt on the plant alone: the safe Bayesian optimisation a control engineer compares with.

SafeOpt (Sui et al., ICML 2015; with a GP instead of a Lipschitz constant, Berkenkamp et al.,
ICRA 2016) queries only where the plant GP's upper confidence bound of the cost is below the
cost limit, starting from a declared safe seed. Among the safe points it keeps

* the **maximisers** (here minimisers of the cost): safe points whose lower bound is below the
  smallest upper bound of the safe set -- they may still be the optimum;
* the **expanders**: safe points where an optimistic answer (the lower bound) would make some
  unsafe point safe -- querying them may grow the safe set;

and queries the one of the largest confidence width among both.

The GP (:func:`plant_gp`) is on ``log J`` with each query's own noise variance (5.36, delta
method), so the bounds are ``exp(m +- beta sd)``. SafeOpt's guarantees assume a kernel known in
advance; fitted freely to a handful of queries, a GP stretches its length-scale over the whole
box and calls it safe. So its prior mean is the cost limit itself (a theta nobody has tried is
as costly as allowed, and only the plant's answers pull the bound below the limit), and its
Matern-5/2 length-scale has a Gamma(3, 6) prior on the unit box (mode 1/3, GPyTorch's former
default), the output scale a Gamma(2, 2) prior (mean 1 nat); both MAP-fitted.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..asktell import History, Recommendation
from ..errors import MixtuneError
from ..problem import TuningProblem
from .base import Strategy, Stream

__all__ = ["SafeOpt", "SafeOptSets", "safeopt_sets", "plant_gp"]


@dataclass
class SafeOptSets:
    """SafeOpt's sets on a candidate set (``log J`` bounds ``lower``/``upper``)."""

    theta: np.ndarray  # candidates, n x d
    lower: np.ndarray
    upper: np.ndarray
    safe: np.ndarray  # n booleans
    maximisers: np.ndarray
    expanders: np.ndarray
    limit: float

    def next_query(self, allowed=None) -> np.ndarray:
        """The maximiser or expander of largest confidence width; with neither (every safe point
        known to the bounds' precision), the safe point of smallest upper bound. ``allowed``: a
        mask the query must also lie in (a model's veto), with the seed always allowed."""
        ok = self.safe if allowed is None else self.safe & np.asarray(allowed, dtype=bool)
        pool = (self.maximisers | self.expanders) & ok
        if not pool.any():
            return self.theta[int(np.argmin(np.where(ok, self.upper, np.inf)))]
        width = np.where(pool, self.upper - self.lower, -np.inf)
        return self.theta[int(np.argmax(width))]


def plant_gp(box, theta, log_cost, log_var, log_limit: float):
    """SafeOpt's GP of ``log J`` from the queries (``theta`` ``n x d``, their ``log J`` and its
    variance), prior mean ``log_limit``: a :class:`~mixtune.surrogates.Surrogate`."""
    import torch
    from botorch.models import SingleTaskGP
    from gpytorch.kernels import MaternKernel, ScaleKernel
    from gpytorch.means import ZeroMean
    from gpytorch.priors import GammaPrior

    from ..optim import fit_seeded
    from ..surrogates import SourceData, Surrogate

    data = SourceData(np.atleast_2d(box), None, None, None, np.asarray(theta, dtype=float).reshape(len(log_cost), -1),
                      np.asarray(log_cost, dtype=float), np.asarray(log_var, dtype=float))
    d = data.box.shape[0]
    kernel = ScaleKernel(MaternKernel(nu=2.5, ard_num_dims=d, lengthscale_prior=GammaPrior(3.0, 6.0)),
                         outputscale_prior=GammaPrior(2.0, 2.0))
    tx = torch.tensor(data.unit(data.q_theta), dtype=torch.float64)
    ty = torch.tensor(data.q_log - log_limit, dtype=torch.float64).unsqueeze(-1)
    tv = torch.tensor(np.maximum(data.q_var, 1e-8), dtype=torch.float64).unsqueeze(-1)
    model = SingleTaskGP(tx, ty, tv, covar_module=kernel, mean_module=ZeroMean(), outcome_transform=None)
    warning = fit_seeded(model)
    gp = Surrogate("plant", data, model, offset=log_limit, scale=1.0)
    gp.fit_warning_ = warning
    return gp


def safeopt_sets(surrogate, candidates, limit: float, beta: float = 2.0, noise_var: float | None = None,
                 always_safe=None) -> SafeOptSets:
    """The safe set, maximisers and expanders of ``surrogate`` (which predicts ``log J``) on
    ``candidates`` (``n x d``) against the cost ``limit``.

    An expander is a safe candidate ``x`` such that one observation of ``log J(x)`` at its lower
    bound, with noise ``noise_var`` (default: the median of the surrogate's query variances),
    brings the upper bound of some unsafe candidate below ``log(limit)``; the update is the
    exact GP conditioning on that fictitious observation, from the posterior's joint covariance.
    ``always_safe``: candidate indices in the safe set whatever the bounds (the declared seed).
    """
    cand = np.asarray(candidates, dtype=float)
    if not (np.isfinite(limit) and limit > 0):
        raise MixtuneError(f"the cost limit {limit} must be a positive cost")
    m, cov = surrogate.predict_log_joint(cand)
    var = np.maximum(np.diag(cov), 0.0)
    sd = np.sqrt(var)
    lower, upper = m - beta * sd, m + beta * sd
    log_h = float(np.log(limit))
    safe = upper <= log_h
    if always_safe is not None:
        safe[np.asarray(always_safe, dtype=int)] = True
    maximisers = safe & (lower <= upper[safe].min()) if safe.any() else safe.copy()
    expanders = np.zeros_like(safe)
    unsafe = ~safe
    if safe.any() and unsafe.any():
        if noise_var is None:
            q = surrogate.data.q_var
            noise_var = float(np.median(q)) if q.size else 0.0
        s_idx, u_idx = np.flatnonzero(safe), np.flatnonzero(unsafe)
        c = cov[np.ix_(s_idx, u_idx)]  # posterior covariance of each safe x with each unsafe x'
        denom = (var[s_idx] + noise_var)[:, None]
        gain = np.divide(c, denom, out=np.zeros_like(c), where=denom > 0)
        new_mean = m[u_idx][None, :] + gain * (lower[s_idx] - m[s_idx])[:, None]
        new_var = np.maximum(var[u_idx][None, :] - gain * c, 0.0)
        expanders[s_idx] = (new_mean + beta * np.sqrt(new_var) <= log_h).any(axis=1)
    return SafeOptSets(cand, lower, upper, safe, maximisers, expanders, float(limit))


class SafeOpt(Strategy):
    """SafeOpt on the plant: no model, the first query at the safe seed, then :class:`SafeOptSets`'
    choice at every step until the budget is spent.

    Parameters
    ----------
    problem : TuningProblem
    safety : mixtune.acquisition.Safety, optional
        The safe seed (``safe_theta``) and the cost limit: ``limit``, else ``limit_factor`` x the
        plant's measured cost of the first query (at the safe seed; there is no model to ask).
        ``beta`` is the confidence bounds' width in sd of ``log J``; ``alpha`` does not apply.
    n_candidates : int
        A grid of that many points in 1-D; in ``d > 1`` a Sobol set of the next power of two,
        scrambled from the seed at every step, with the queried thetas added.
    seed : int or numpy.random.SeedSequence

    ``theta*`` is the minimiser of the GP's predicted cost over the safe set, the rule ``auto``
    uses too, so that a comparison of the two isolates where they query.
    """

    name = "safeopt"
    uses_model = False

    def __init__(self, problem: TuningProblem, safety=None, n_candidates: int = 201, seed=0):
        from ..acquisition import Safety

        super().__init__(problem, seed=seed)
        self.safety = Safety() if safety is None else safety
        self.safety.theta0(problem.box)  # validate now, not at the first query
        if int(n_candidates) < 2:
            raise MixtuneError(f"n_candidates={n_candidates} must be >= 2")
        self.n_candidates = int(n_candidates)
        self._memo: dict = {}

    def cost_limit(self, history) -> float | None:
        """``safety.limit``, else ``limit_factor`` x the first query's measured cost (``None`` before it)."""
        return self._limit(self.model_free(history))

    def _limit(self, mf) -> float | None:
        if self.safety.limit is not None:
            return float(self.safety.limit)
        return None if not mf else float(self.safety.limit_factor * mf[0].mean)

    def _candidates(self, history) -> np.ndarray:
        box = self.problem.box
        queried = np.array([r.theta for r in History(history).queries]).reshape(-1, box.shape[0])
        t0 = self.safety.theta0(box)[None, :]
        if box.shape[0] == 1:
            base = np.linspace(box[0, 0], box[0, 1], self.n_candidates)[:, None]
        else:
            from scipy.stats import qmc

            m = int(np.ceil(np.log2(self.n_candidates)))
            rng = self._rng(Stream.PROPOSE, len(history), 1)
            base = box[:, 0] + qmc.Sobol(box.shape[0], seed=rng).random_base2(m) * (box[:, 1] - box[:, 0])
        return np.vstack([t0, queried, base])  # the seed first: index 0 is always safe

    def sets(self, history) -> tuple[SafeOptSets, object] | None:
        """SafeOpt's sets and the plant GP after ``history`` (``None`` before the first query)."""
        ids = History(history).ids
        if ids in self._memo:
            return self._memo[ids]
        mf = self.model_free(history)
        if not mf:
            return None
        if not all(e.mean > 0 and np.isfinite(e.mean) for e in mf):
            raise MixtuneError("SafeOpt fits log J: every query's cost must be positive and finite")
        mean, var = np.array([e.mean for e in mf]), np.array([e.var_mean for e in mf])
        limit = self._limit(mf)  # the queries' estimates are made once per history
        gp = plant_gp(self.problem.box, np.array([e.theta for e in mf]), np.log(mean), var / mean**2, np.log(limit))
        out = safeopt_sets(gp, self._candidates(history), limit, self.safety.beta, always_safe=[0])
        self._memo = {ids: (out, gp)}
        return out, gp

    def propose(self, history, step, budget_left):
        if budget_left < self.problem.spec.L:
            return None
        state = self.sets(history)
        if state is None:
            return self._query(self.safety.theta0(self.problem.box))
        return self._query(state[0].next_query())

    def recommend(self, history, design=None) -> Recommendation | None:
        from ..acquisition import SafeSet

        if design is not None:
            return self.fusion(history, design)
        state = self.sets(history)
        if state is None:
            return None
        sets, gp = state
        m, v = gp.predict_log(sets.theta)
        i = int(np.argmin(np.where(sets.safe, m, np.inf)))
        sd = float(np.sqrt(max(v[i], 0.0)))
        n = sets.theta.shape[0]
        safe = SafeSet(theta=sets.theta, mask=sets.safe, limit=sets.limit, exceed_fraction=np.full(n, np.nan),
                       unstable_fraction=np.full(n, np.nan), ucb=np.exp(sets.upper), guard=gp)
        return Recommendation(theta_star=sets.theta[i].copy(), predicted_cost=float(np.exp(m[i])),
                              band=(float(np.exp(m[i] - 1.96 * sd)), float(np.exp(m[i] + 1.96 * sd))),
                              surrogate=gp, evidence=self.evidence(history), surrogate_name=gp.name,
                              cost_limit=sets.limit, safe_set=safe, fit_warning=getattr(gp, "fit_warning_", None))
