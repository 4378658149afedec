"""Fusion + acquisition time per query of ``auto`` for ``d = 1 ... 4``.

What ``auto`` does after each new plant query, with the model-based curve already computed
(the Monte Carlo engine is timed by ``mc-engine``): fit the three surrogates to the new data
(the fits on the earlier queries are cached, as in a study), select one, fit the shape guard, the
safe set on ``2^(4 + d)`` candidates (101 in 1-D), the LCB over the safe candidates, its
refinement by ``optimize_acqf`` with the exceed-fraction check of the refined points, and the
refined ``theta*``. The peer is the thesis's fusion on the same points: one
:class:`~mixtune.fusion.FusionGP` fit and LogEI on its candidate set (what ``bo-plant``
does per query). Synthetic data: a quadratic bowl as the model, the plant 20 % costlier
with a smooth discrepancy, 200 sampled model curves.
"""

from __future__ import annotations

import numpy as np
from scipy.stats import qmc
from threadpoolctl import threadpool_limits

from . import Figure, timed

__all__ = ["run", "query_time"]


def _bowl(theta):
    return np.log(1.0 + 5.0 * np.sum((theta - 0.4) ** 2, axis=1))


def _case(d: int, n_queries: int, seed: int):
    from ..estimate import ModelBasedCost
    from ..surrogates import SourceData

    rng = np.random.default_rng(seed)
    box = np.array([[0.0, 1.0]] * d)
    cand = np.linspace(0, 1, 101)[:, None] if d == 1 else qmc.Sobol(d, seed=0).random_base2(4 + d)
    m = _bowl(cand)
    returns = np.exp(m + 0.1 * rng.standard_normal((200, cand.shape[0])))
    q = rng.uniform(0.2, 0.6, (n_queries, d))
    ql = _bowl(q) + 0.2 + 0.1 * np.sin(3 * q[:, 0]) + 0.02 * rng.standard_normal(n_queries)
    data = SourceData(box, cand, m, np.full(cand.shape[0], 1e-3), q, ql, np.full(n_queries, 4e-4),
                      mb_samples=np.log(returns))
    mb = ModelBasedCost(theta=cand, mean=np.exp(m), var=np.full(cand.shape[0], 1e-3), returns=returns,
                        unstable_fraction=np.zeros(cand.shape[0]), open_loop_unstable_fraction=0.0)
    return data, mb, rng


def query_time(d: int, n_queries: int = 3, seed: int = 0, repeat: int = 3) -> tuple[float, float]:
    """Seconds of ``auto``'s work after query ``n_queries``, and of the peer, best of ``repeat``."""
    from ..acquisition import Safety, propose, refine_safely, safe_set
    from ..fusion import LOG_DESIGN, FusionGP
    from ..strategies import next_query
    from ..surrogates import fit_surrogate, select

    data, mb, rng = _case(d, n_queries, seed)
    names = ("data", "discrepancy", "cokriging")
    safety = Safety(safe_theta=tuple([0.4] * d), limit=50.0)
    returns_at = lambda th: np.exp(_bowl(th) + 0.1 * rng.standard_normal((200, len(th))))  # noqa: E731

    def ours():
        fits = {}
        for name in names:  # what earlier tells cached: every fit on fewer queries
            for i in range(n_queries):
                fits[(name, i)] = fit_surrogate(name, data.first(i))

        def work():
            f = dict(fits)
            surrogate, _ = select(data, names, f)
            guard = f.get(("discrepancy", n_queries)) or fit_surrogate("discrepancy", data)
            safe = safe_set(data.mb_theta, fit_surrogate("guard", data), safety, 50.0, mb)  # the shape guard
            th = propose(guard, safe.theta, safe.mask, kind="lcb")
            if d > 1:
                best = float(guard.predict_log(data.q_theta)[0].min())
                refine_safely(guard, safe.guard, safe, safety, returns_at, kind="lcb", best_log=best)
                refine_safely(surrogate, safe.guard, safe, safety, returns_at, kind="mean")
            return th

        return timed(work, repeat)[0]

    def peer():
        th = np.concatenate([data.mb_theta, data.q_theta])
        y = np.exp(np.concatenate([data.mb_log, data.q_log]))
        v = np.concatenate([data.mb_var, data.q_var]) * y**2

        def work():
            gp = FusionGP(data.box, LOG_DESIGN).fit(th, y, v)
            return next_query(gp)

        return timed(work, repeat)[0]

    with threadpool_limits(1):
        return ours(), peer()


def run(full: bool = False) -> list[Figure]:
    out = []
    for d in (1, 2, 3, 4):
        t, p = query_time(d, repeat=3 if full else 1)
        out.append(Figure("fusion-acquisition", f"auto, fusion + acquisition after query 3, d = {d}", t, "s",
                          peer="thesis fusion + LogEI on its candidates (bo-plant)", peer_value=p, ratio=p / t,
                          notes={"candidates": 101 if d == 1 else 2 ** (4 + d), "sampled_models": 200}))
    return out
