"""Where to query next, where it is safe to, and which theta to deploy.

Three separate steps on a fitted :class:`~mixtune.surrogates.Surrogate` (which
predicts ``log J_plant``) and a set of candidate thetas:

* :func:`safe_set` -- the thetas a query may use: at most a fraction ``alpha``
  of the sampled models' ``L``-step returns exceed the cost limit there, and the
  upper confidence bound of the predicted plant cost is below it (SafeOpt-style:
  the set grows where queries confirm the prediction). The safe seed theta is
  always in it.
* :func:`propose` -- the acquisition: BoTorch's ``LogExpectedImprovement`` or
  ``UpperConfidenceBound`` (as a lower confidence bound for minimisation) over
  the safe candidates, or the thesis's proposal (Sec. 5.4, future work): draw
  theta with a density inversely proportional to the model-based cost, with a
  share of uniform draws for exploration; or the knowledge gradient
  (:func:`knowledge_gradient`): the expected fall of the smallest predicted cost
  that one more query at a candidate buys.
* :func:`choose` -- the candidate of the smallest predicted plant cost;
  :func:`theta_star` -- the safe theta to deploy (past the queries, penalised by
  the uncertainty extrapolating adds).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, replace

import numpy as np

from .errors import MixtuneError

__all__ = ["Safety", "SafeSet", "safe_set", "grow_from_plant", "check_points", "propose", "refine", "refine_safely", "theta_star", "choose", "knowledge_gradient", "ACQUISITIONS"]

#: Acquisition names :func:`propose` knows.
ACQUISITIONS = ("logei", "lcb", "model-density", "kg")

#: Gauss-Hermite nodes of :func:`knowledge_gradient`'s expectation over the next answer
_KG_NODES = 64


@dataclass(frozen=True)
class Safety:
    """The safety contract of the queries.

    Attributes
    ----------
    safe_theta : sequence of float or None
        A theta the user declares safe (on the prototype theta = 0, the open
        loop); ``None``: the lower corner of ``Theta``.
    limit_factor : float
        The cost limit is ``limit_factor`` times the model-based cost at
        ``safe_theta`` (unless ``limit`` is given).
    limit : float or None
        An absolute cost limit (the same units as the return).
    alpha : float
        Largest admitted fraction of sampled models whose ``L``-step return
        exceeds the limit at a queried theta (:class:`~mixtune.strategies.SafeSequential`
        judges each at its worst over a gain error the size of the model's misfit:
        :meth:`~mixtune.evidence.ModelEvidence.safety_cost_at`); ``1`` switches the model
        check off.
    beta : float
        Width of the confidence bound of the predicted plant cost, in standard
        deviations of ``log J``; ``inf`` switches the plant check off.
    """

    safe_theta: tuple | None = None
    limit_factor: float = 2.0
    limit: float | None = None
    alpha: float = 0.05
    beta: float = 2.0

    def __post_init__(self):
        if not (np.isfinite(self.limit_factor) and self.limit_factor > 1):
            raise MixtuneError(f"limit_factor={self.limit_factor} must be > 1 (a multiple of the safe theta's cost)")
        if self.limit is not None and not (np.isfinite(self.limit) and self.limit > 0):
            raise MixtuneError(f"limit={self.limit} must be a positive cost")
        if not 0 <= self.alpha <= 1:
            raise MixtuneError(f"alpha={self.alpha} must lie in [0, 1]")
        if not self.beta >= 0:
            raise MixtuneError(f"beta={self.beta} must be >= 0")

    def theta0(self, box: np.ndarray) -> np.ndarray:
        t = box[:, 0].copy() if self.safe_theta is None else np.asarray(self.safe_theta, dtype=float).reshape(-1)
        if t.size != box.shape[0] or np.any(t < box[:, 0]) or np.any(t > box[:, 1]):
            raise MixtuneError(f"the safe theta {t.tolist()} must be a point of Theta = {box.tolist()}")
        return t


@dataclass
class SafeSet:
    """The safe set on a candidate set, with what decided it (for reports and figures)."""

    theta: np.ndarray  # candidates, n x d
    mask: np.ndarray  # n booleans
    limit: float
    exceed_fraction: np.ndarray  # sampled models over the limit (NaN: no model)
    unstable_fraction: np.ndarray  # asymptotically unstable sampled loops (reported beside it)
    ucb: np.ndarray  # upper confidence bound of the predicted plant cost
    guard: object = None  # the surrogate whose confidence bound decided
    outside_fraction: np.ndarray | None = None  # sampled models leaving the output limits (None: no limits)
    seed: int | None = None  # the candidate of the declared safe theta
    veto_weight: float = 1.0  # how much of its veto the model keeps (:func:`grow_from_plant`)
    plant: object = None  # the plant GP's SafeOpt sets that grew the set (None: the model decided alone)

    @property
    def size(self) -> float:
        return float(self.mask.mean())

    def interval(self) -> tuple[float, float] | None:
        """``(low, high)`` of the safe candidates in 1-D (``None`` if empty or d > 1)."""
        if self.theta.shape[1] != 1 or not self.mask.any():
            return None
        t = self.theta[self.mask, 0]
        return float(t.min()), float(t.max())


def cost_limit(safety: Safety, box, mb_theta, mb_mean, cost_at=None) -> float:
    """The cost limit: ``safety.limit``, else ``limit_factor`` x the model's cost at the safe theta.

    The model's cost there is the curve's value when the safe theta is one of its points, else
    ``cost_at(theta)`` (the same sampled models evaluated there, a
    :class:`~mixtune.estimate.ModelBasedCost`); without ``cost_at``, the nearest point's value.
    """
    if safety.limit is not None:
        return float(safety.limit)
    if mb_theta is None:
        raise MixtuneError("without a model the cost limit cannot be derived; give [safety] limit")
    t0 = safety.theta0(np.atleast_2d(box))
    pts = np.asarray(mb_theta).reshape(len(mb_mean), -1)
    i = int(np.argmin(np.linalg.norm(pts - t0, axis=1)))
    if cost_at is not None and not np.array_equal(pts[i], t0):
        return float(safety.limit_factor * cost_at(t0[None, :]).mean[0])
    return float(safety.limit_factor * mb_mean[i])


def seed_index(candidates, safety: Safety, box) -> int:
    """The candidate that stands for the declared safe theta: the nearest one."""
    cand = np.asarray(candidates, dtype=float)
    return int(np.argmin(np.linalg.norm(cand - safety.theta0(box), axis=1)))


def safe_set(candidates, guard, safety: Safety, limit: float, mb=None) -> SafeSet:
    """The safe candidates.

    ``guard``: the surrogate whose confidence bound decides (the strategies use
    the discrepancy surrogate, which never trusts the model more than its prior
    allows). ``mb``: a :class:`~mixtune.estimate.ModelBasedCost` evaluated at
    exactly ``candidates``, or ``None`` without a model. A sampled model counts
    as over the limit when its return, corrected by the discrepancy the queries
    have shown (``guard.discrepancy``), exceeds it.
    """
    cand = np.asarray(candidates, dtype=float)
    n = cand.shape[0]
    if mb is not None and (mb.theta.shape != cand.shape or not np.allclose(mb.theta, cand)):
        raise MixtuneError("the model-based cost must be evaluated at the candidate thetas of the safe set")
    mask, exceed, ucb = check_points(cand, guard, safety, limit, mb)
    unstable = np.full(n, np.nan) if mb is None else np.asarray(mb.unstable_fraction, dtype=float)
    seed = seed_index(cand, safety, guard.data.box)
    mask[seed] = True  # the declared safe theta
    return SafeSet(theta=cand, mask=mask, limit=float(limit), exceed_fraction=exceed, unstable_fraction=unstable,
                   ucb=ucb, guard=guard, outside_fraction=None if mb is None else mb.outside_fraction, seed=seed)


def grow_from_plant(safe: SafeSet, plant_sets, weight: float, alpha: float, beta: float,
                    guard_weight: float | None = None) -> SafeSet:
    """The safe set of a model the plant has contradicted, weighing the model's safety checks
    against the plant GP's by ``weight`` (:func:`mixtune.checks.veto_weight`).

    Each side's risk is its probability of being over the limit over the probability it admits:
    the model's, the larger of the sampled models' fraction over the cost limit (or outside the
    output limits) over ``alpha`` and the guard's probability of ``log J`` over the limit over
    ``Phi(-beta)``; the plant's, the plant GP's probability over the limit
    (``plant_sets``, :class:`~mixtune.strategies.safeopt.SafeOptSets` on the same candidates)
    over ``Phi(-beta)``. A candidate is safe when ``weight x model's + (1 - weight) x plant's
    <= 1``: with ``weight = 1`` this is :func:`safe_set`'s rule, with ``weight = 0`` SafeOpt's.
    With ``guard_weight`` the guard's risk is weighed on its own: a candidate is safe when also
    ``guard_weight x guard's + (1 - guard_weight) x plant's <= 1`` (and the sampled models' alone
    are weighed by ``weight``). The declared safe theta stays safe.
    """
    from scipy.stats import norm

    if plant_sets.theta.shape != safe.theta.shape or not np.allclose(plant_sets.theta, safe.theta):
        raise MixtuneError("the plant GP's sets must be computed on the safe set's candidates")
    for w in (weight, 0.0 if guard_weight is None else guard_weight):
        if not 0.0 <= w <= 1.0:
            raise MixtuneError(f"the veto weight {w} must lie in [0, 1]")
    if not np.isfinite(beta):  # the plant check is off: the model decides alone
        return safe
    log_h, tail = float(np.log(safe.limit)), float(norm.sf(beta))

    def over(mean, sd):
        with np.errstate(divide="ignore", invalid="ignore"):
            p = norm.sf((log_h - mean) / sd)
        return np.where(sd > 0, p, (mean > log_h).astype(float))

    frac = np.zeros(safe.mask.shape)
    for f in (safe.exceed_fraction, safe.outside_fraction):
        if f is not None:
            frac = np.maximum(frac, np.nan_to_num(np.asarray(f, dtype=float), nan=0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        r_frac = frac / alpha if alpha > 0 else np.where(frac > 0, np.inf, 0.0)
    m, v = safe.guard.predict_log(safe.theta)
    r_guard = over(m, np.sqrt(np.maximum(v, 0.0))) / tail
    r_model = np.maximum(r_frac, r_guard) if guard_weight is None else r_frac
    pm = 0.5 * (plant_sets.upper + plant_sets.lower)
    ps = (plant_sets.upper - plant_sets.lower) / (2.0 * beta) if beta > 0 else np.zeros_like(pm)
    r_plant = over(pm, ps) / tail
    with np.errstate(invalid="ignore"):
        mask = weight * r_model + (1.0 - weight) * r_plant <= 1.0
        if guard_weight is not None:
            mask &= guard_weight * r_guard + (1.0 - guard_weight) * r_plant <= 1.0
    if safe.seed is not None:
        mask[safe.seed] = True
    return replace(safe, mask=mask, veto_weight=float(weight), plant=plant_sets)


def check_points(theta, guard, safety: Safety, limit: float, returns=None):
    """The safety checks at arbitrary thetas: ``(safe, exceed_fraction, ucb)``.

    ``returns``: the sampled models' ``L``-step returns at ``theta`` (``M x n``), or their
    :class:`~mixtune.estimate.ModelBasedCost` there, or ``None`` without a model (the exceed
    fraction is then NaN and not checked). A sampled model counts as over the limit when its
    return, corrected by the discrepancy the queries have shown (``guard.discrepancy``), exceeds
    it. With output limits (a cost whose ``outside_fraction`` is set), at most ``alpha`` of the
    sampled models may leave them too.
    """
    outside = getattr(returns, "outside_fraction", None)
    returns = getattr(returns, "returns", returns)
    theta = np.asarray(theta, dtype=float).reshape(-1, guard.data.box.shape[0])
    n = theta.shape[0]
    m, v = guard.predict_log(theta)
    if returns is not None:
        disc = guard.discrepancy(theta)
        shift = np.zeros(n) if disc is None else disc
        with np.errstate(over="ignore", divide="ignore"):
            exceed = (np.log(np.maximum(np.asarray(returns, dtype=float), 1e-300)) + shift > np.log(limit)).mean(axis=0)
    else:
        exceed = np.full(n, np.nan)
    with np.errstate(over="ignore"):
        ucb = np.exp(m + safety.beta * np.sqrt(v)) if np.isfinite(safety.beta) else np.zeros(n)
    mask = ucb < limit
    if returns is not None and safety.alpha < 1:
        mask &= exceed <= safety.alpha
    if outside is not None:
        mask &= np.asarray(outside) <= safety.alpha
    return mask, exceed, ucb


def _acquisition(surrogate, kind: str, best_log: float, beta: float):
    """The BoTorch acquisition of ``kind`` on the surrogate's model (larger is better):
    LogEI, the lower confidence bound (negated) or the posterior mean (negated)."""
    from botorch.acquisition import PosteriorMean
    from botorch.acquisition.analytic import LogExpectedImprovement, UpperConfidenceBound

    model = surrogate.model
    if kind == "mean":
        return PosteriorMean(model, maximize=False)
    if kind == "logei":
        # the BoTorch model's outcome is (log J - offset) / scale
        return LogExpectedImprovement(model, best_f=(best_log - surrogate.offset) / surrogate.scale, maximize=False)
    return UpperConfidenceBound(model, beta=beta**2, maximize=False)  # -(mu - beta sigma)


def refine(surrogate, starts, kind: str = "lcb", best_log: float = 0.0, beta: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """Local optima of the acquisition ``kind`` ('logei', 'lcb' or 'mean') from each start
    (``n x d`` thetas), by BoTorch's ``optimize_acqf`` (L-BFGS-B in ``Theta``).

    Returns the optima (``n x d``, one per start, in the order of their values, best
    first) and the acquisition values. A candidate set alone pins every query and
    ``theta*`` to its points, which in ``d > 1`` are far apart.
    """
    from .optim import local_optima

    data = surrogate.data
    box = data.box
    if surrogate.task is not None:
        raise MixtuneError("refine needs a single-output surrogate; the two-task GP's candidates are not refined")
    x, vals = local_optima(_acquisition(surrogate, kind, best_log, beta), data.unit(starts))
    order = np.argsort(-vals)
    return box[:, 0] + x[order] * (box[:, 1] - box[:, 0]), vals[order]


def _botorch_values(surrogate, cand: np.ndarray, kind: str, best_log: float, beta: float) -> np.ndarray:
    import torch

    with torch.no_grad():
        return _acquisition(surrogate, kind, best_log, beta)(surrogate._x(cand).unsqueeze(-2)).numpy()


def knowledge_gradient(mean, cov, noise_var: float) -> np.ndarray:
    """The knowledge gradient of each candidate (Frazier, Powell & Dayanik 2009): how far the
    smallest posterior mean over the candidates is expected to fall if the next observation,
    with noise variance ``noise_var``, is made there.

    ``mean`` (``n``) and ``cov`` (``n x n``) are the joint posterior at the candidates. After an
    answer at ``i`` the mean is ``mean + cov[:, i] / sqrt(cov[i, i] + noise_var) Z`` with
    ``Z ~ N(0, 1)``; the expectation over ``Z`` is by Gauss-Hermite quadrature. A candidate whose
    answer is already known (no posterior variance) is worth 0: no query is spent there."""
    mean, cov = np.asarray(mean, dtype=float), np.asarray(cov, dtype=float)
    z, w = np.polynomial.hermite_e.hermegauss(_KG_NODES)
    w = w / w.sum()
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0) + max(float(noise_var), 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        b = np.where(sd > 0, cov / sd, 0.0)  # b[j, i]: how candidate j's mean moves with an answer at i
    best = float(mean.min())
    out = np.empty(mean.size)
    block = max(1, 2**22 // max(mean.size * z.size, 1))
    for lo in range(0, mean.size, block):
        bi = b[:, lo:lo + block].T  # (i, j)
        after = (mean[None, :, None] + bi[:, :, None] * z[None, None, :]).min(axis=1)  # (i, nodes)
        out[lo:lo + block] = best - after @ w
    return np.maximum(out, 0.0)


def propose(surrogate, candidates, mask=None, kind: str = "logei", rng=None, best_log: float | None = None,
            beta: float = 2.0, mb_mean=None, explore: float = 0.2) -> np.ndarray:
    """The next theta among the (safe) candidates.

    ``best_log``: the incumbent ``log J`` for LogEI (default: the smallest
    predicted value at the queried thetas, or over the candidates before any
    query). ``model-density`` needs ``mb_mean`` (the model-based cost at the
    candidates) and ``rng``.
    """
    cand = np.asarray(candidates, dtype=float)
    mask = np.ones(cand.shape[0], bool) if mask is None else np.asarray(mask, bool)
    if not mask.any():
        raise MixtuneError("the safe set is empty: no candidate may be queried")
    idx = np.flatnonzero(mask)
    if kind == "model-density":
        if mb_mean is None or rng is None:
            raise MixtuneError("the model-density proposal needs the model-based cost and a random generator")
        w = 1.0 / np.maximum(np.asarray(mb_mean, dtype=float)[idx], 1e-300)
        p = (1 - explore) * w / w.sum() + explore / idx.size
        return cand[rng.choice(idx, p=p / p.sum())]
    if kind == "kg":
        d = surrogate.data
        # the next answer is as noisy as the queries' so far (before any, as the model's spread)
        noise = float(np.median(d.q_var)) if d.n_queries else float(np.median(d.mb_var)) if d.mb_var is not None else 0.0
        m, c = surrogate.predict_log_joint(cand[idx])
        return cand[idx[int(np.argmax(knowledge_gradient(m, c, noise)))]]
    if kind not in ("logei", "lcb"):
        raise MixtuneError(f"unknown acquisition {kind!r}; choose from {', '.join(ACQUISITIONS)}")
    if best_log is None:
        d = surrogate.data
        pts = d.q_theta if d.n_queries else cand[idx]
        best_log = float(surrogate.predict_log(pts)[0].min())
    vals = _botorch_values(surrogate, cand[idx], kind, best_log, beta)
    return cand[idx[int(np.argmax(vals))]]


def choose(surrogate, candidates, mask=None) -> np.ndarray:
    """The candidate with the smallest predicted plant cost (within ``mask``)."""
    cand = np.asarray(candidates, dtype=float)
    m, _ = surrogate.predict_log(cand)
    if mask is not None and np.any(mask):
        m = np.where(mask, m, np.inf)
    return cand[int(np.argmin(m))]


def refine_safely(surrogate, guard, safe: SafeSet, safety: Safety, returns_at=None, kind: str = "mean",
                  best_log: float = 0.0, beta: float = 2.0, n_starts: int = 5) -> np.ndarray | None:
    """The best local optimum of the acquisition ``kind`` on ``surrogate`` started from the best
    ``n_starts`` safe candidates that passes both safety checks (:func:`check_points`, judged by
    ``guard``), or ``None`` when none does.

    ``returns_at(theta)``: the same sampled models' returns at new thetas (``M x n``, or their
    :class:`~mixtune.estimate.ModelBasedCost`); ``None`` without a model. The refined point is
    checked exactly like a candidate: the safe set is a rule, and the candidates only seed the search.
    """
    idx = np.flatnonzero(safe.mask)
    if idx.size == 0:
        return None
    cand = safe.theta[idx]
    if kind == "mean":
        score = -surrogate.predict_log(cand)[0]
    else:
        score = _botorch_values(surrogate, cand, kind, best_log, beta)
    starts = cand[np.argsort(-score)[: int(n_starts)]]
    thetas, _ = refine(surrogate, starts, kind, best_log, beta)
    ok, _, _ = check_points(thetas, guard, safety, safe.limit, None if returns_at is None else returns_at(thetas))
    return thetas[int(np.argmax(ok))].copy() if ok.any() else None


#: In ``d = 1``, once the plant has contradicted the model, a ``theta*`` past the queries counts
#: with its predicted ``log J`` plus this many times the sd it gained over the outermost query's
#: (the upper end of a two-sided 95 % interval of what extrapolating added); between the queries,
#: with its mean. Past the queries the surrogate extrapolates the model's shape, and on a biased
#: model (ARX(2,2) on the prototype) its mean put theta* on the rise to the stability margin. A
#: bound on the whole sd, everywhere, would pull theta* towards the queries themselves, where the
#: sd is smallest.
RECOMMEND_Z = 1.96


def theta_star(surrogate, safe: SafeSet, safety: Safety, returns_at=None, spacing: float | None = None,
               extrapolated: bool = True) -> np.ndarray:
    """``theta*``: the minimiser of the predicted plant cost over the safe set, a theta past the
    queries (``d = 1``) penalised by the sd that extrapolating added (:data:`RECOMMEND_Z`), unless
    ``extrapolated`` is false (the strategies pass whether the plant has contradicted the model:
    past the queries the surrogate's mean is the model's shape, and an uncontradicted model is
    what the extrapolation rests on). Then, past the queries (from one candidate ``spacing``
    beyond the outermost on), the predicted cost falls no faster than the model's own curve
    (the sampled models' mean ``log J``):
    a surrogate that weighs the model's points by the sampled models' spread gives little weight
    to the points near the stability margin, where a few models' returns explode, and would
    otherwise carry the fall before it on through the rise that every model sees.

    The best safe candidate is refined: in ``d = 1`` by a bounded scalar
    minimisation between its neighbours (``spacing``: the candidates' spacing; a candidate grid
    alone costs regret at a sharp optimum), in ``d > 1`` by the mean's gradients from the best safe
    candidates (:func:`refine_safely`). A refined point is kept only if it scores lower and it
    passes both safety checks (:func:`check_points`, with the same sampled models:
    ``returns_at(theta)``) judged by the safe set's guard.
    """
    from scipy import optimize

    q = np.asarray(surrogate.data.q_theta, dtype=float)
    edges = shape = None
    if q.shape[0] and q.shape[1] == 1:  # the queries' outermost thetas and the sd there
        edges = np.array([q.min(), q.max()])
        edge_sd = np.sqrt(np.maximum(surrogate.predict_log(edges[:, None])[1], 0.0))
        if not extrapolated and surrogate.data.mb_log is not None:
            gx = np.asarray(surrogate.data.mb_theta, dtype=float)[:, 0]
            order = np.argsort(gx)
            gx, gy = gx[order], np.asarray(surrogate.data.mb_log, dtype=float)[order]

            shape = functools.partial(np.interp, xp=gx, fp=gy)  # the model's log J, piecewise linear

            # from one candidate spacing past the queries on: between candidates the refinement
            # decides, where a piecewise-linear curve between coarse model points cannot tell
            # where the optimum lies (it would pull theta* onto the query)
            slack = 0.0 if spacing is None else float(spacing)
            turn = np.array([edges[0] - slack, edges[1] + slack])
            turn_m = surrogate.predict_log(turn[:, None])[0]
            turn_shape = shape(turn)

    def objective(t):
        m, v = surrogate.predict_log(t)
        if edges is None:
            return m
        x = np.asarray(t, dtype=float)[:, 0]
        if shape is not None:
            side = np.where(x < edges[0], 0, 1)
            beyond = (x < turn[0]) | (x > turn[1])
            floor = turn_m[side] + shape(x) - turn_shape[side]
            return np.where(beyond, np.maximum(m, floor), m)
        if not extrapolated:
            return m
        # past the queries, the sd the surrogate gained by extrapolating from the nearest one
        ref = np.where(x < edges[0], edge_sd[0], edge_sd[1])
        beyond = (x < edges[0]) | (x > edges[1])
        return m + np.where(beyond, RECOMMEND_Z * np.maximum(np.sqrt(np.maximum(v, 0.0)) - ref, 0.0), 0.0)

    cand = np.asarray(safe.theta, dtype=float)
    bound = objective(cand)
    if np.any(safe.mask):
        bound = np.where(safe.mask, bound, np.inf)
    th = cand[int(np.argmin(bound))]
    if surrogate.task is not None:
        return th
    box = surrogate.data.box
    if box.shape[0] == 1:
        lo, hi = max(box[0, 0], th[0] - spacing), min(box[0, 1], th[0] + spacing)
        if safe.plant is not None:
            # weighed against the plant GP, safety is decided on the candidates: stay on the side
            # of each neighbour that is safe
            t = safe.theta[:, 0]
            below, above = np.flatnonzero(t < th[0]), np.flatnonzero(t > th[0])
            if below.size and not safe.mask[below[np.argmax(t[below])]]:
                lo = th[0]
            if above.size and not safe.mask[above[np.argmin(t[above])]]:
                hi = th[0]
        res = optimize.minimize_scalar(lambda t: objective(np.array([[t]]))[0], bounds=(lo, hi),
                                       method="bounded", options={"xatol": 1e-4 * spacing})
        cand = np.array([res.x])
        if objective(cand[None, :])[0] >= objective(th[None, :])[0]:
            return th
        if safe.plant is not None:
            return cand
        ok = check_points(cand[None, :], safe.guard, safety, safe.limit,
                          None if returns_at is None else returns_at(cand[None, :]))[0]
        return cand if ok[0] else th
    refined = refine_safely(surrogate, safe.guard, safe, safety, returns_at, kind="mean")
    if refined is None or objective(refined[None, :])[0] > objective(th[None, :])[0]:
        return th
    return refined
