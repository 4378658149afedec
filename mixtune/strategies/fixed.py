"""The thesis's fixed splits (Sec. 5.3.1) and Bayesian optimisation on the plant alone."""

from __future__ import annotations

import numpy as np

from ..asktell import History
from ..errors import MixtuneError
from ..fusion import FusionGP, GPDesign
from ..problem import TuningProblem
from .base import DEFAULT_DESIGN, Strategy

__all__ = ["FixedSplit", "BOPlant", "next_query"]


class FixedSplit(Strategy):
    """``N_mb`` white-noise identification samples, then ``k`` queries uniform in ``Theta``.

    ``k = 0`` is the model-based strategy, ``N_mb = 0`` the model-free one.
    By default ``N_mb = N_tot - k L`` (0 when ``k`` is the largest that fits).
    """

    def __init__(self, problem: TuningProblem, n_queries: int, n_mb: int | None = None,
                 design: GPDesign = DEFAULT_DESIGN, seed=0):
        super().__init__(problem, design, seed)
        k, m, L = int(n_queries), problem.max_queries, problem.spec.L
        if not 0 <= k <= m:
            raise MixtuneError(f"{k} queries of L={L} samples do not fit a budget of {problem.n_total}; "
                               f"use at most {m} queries or raise the budget")
        if n_mb is None:
            n_mb = problem.n_total - k * L if k < m and problem.simulator is None else 0
        if problem.simulator is not None and n_mb:
            raise MixtuneError("with a simulator as the model nothing is identified; leave N_mb at 0")
        if n_mb < 0 or n_mb + k * L > problem.n_total:
            raise MixtuneError(f"N_mb = {n_mb} plus {k} queries of {L} exceed the budget of {problem.n_total}")
        self.n_queries, self.n_mb = k, int(n_mb)

    @property
    def name(self) -> str:
        if self.n_queries == 0:
            return "model-based"
        if self.n_mb == 0 and self.problem.simulator is None:
            return "model-free"
        return f"mixed-{self.n_queries}"

    def propose(self, history, step, budget_left):
        h = History(history)
        if self.n_mb > 0 and not h.identification:
            return self._identification(step, self.n_mb)
        if len(h.queries) < self.n_queries:
            return self._uniform_query(step)
        return None


class BOPlant(Strategy):
    """Bayesian optimisation on the plant alone: LogEI on the fusion GP of model-free points.

    The first query is uniform in ``Theta``; each later one maximises BoTorch's
    ``LogExpectedImprovement`` (minimisation, ``best_f`` the smallest posterior
    mean at the queried points) over a dense grid, until the budget is spent.
    """

    name = "bo-plant"
    uses_model = False

    def __init__(self, problem: TuningProblem, design: GPDesign = DEFAULT_DESIGN, seed=0, n_grid: int = 501):
        super().__init__(problem, design, seed)
        self.n_grid = n_grid

    def propose(self, history, step, budget_left):
        if budget_left < self.problem.spec.L:
            return None
        if not History(history).queries:
            return self._uniform_query(step)
        return self._query(next_query(self.recommend(history).surrogate, self.n_grid))


def next_query(gp: FusionGP, n_grid: int = 501) -> np.ndarray:
    """The theta that maximises LogEI (minimisation) under the fitted GP (dense grid or Sobol set)."""
    import torch
    from botorch.acquisition.analytic import LogExpectedImprovement

    model = gp.model_
    box = gp._bounds()
    cand = gp._candidates(box) if box.shape[0] > 1 else np.linspace(box[0, 0], box[0, 1], int(n_grid))[:, None]
    x = (cand - box[:, 0]) / (box[:, 1] - box[:, 0])
    with torch.no_grad():
        best = float(model.posterior(model.train_inputs[0]).mean.min())
        acq = LogExpectedImprovement(model, best_f=best, maximize=False)
        vals = acq(torch.tensor(x, dtype=torch.float64).unsqueeze(-2))
    return cand[int(torch.argmax(vals))]
