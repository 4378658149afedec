"""Sequential strategies: one interface for every way of spending the budget.

A strategy looks at the history of a study (the experiments told so far) and
proposes the next experiment -- an identification input of ``N`` samples or a
``theta`` to run in closed loop for ``L`` samples -- or ``None`` when it has
spent what it planned. Its recommendation ``theta*`` is computed from the same
history. A strategy keeps no state of its own (only a cache of fits), and every
random draw is derived from its seed and the step number, so a study resumed
from its store continues exactly where it stopped.

The strategies of Sec. 5.3.1 are :class:`FixedSplit` (model-based, mixed-k,
model-free: ``N_mb + k L <= N_tot``, queries uniform in ``Theta``);
:class:`BOPlant` is Bayesian optimisation on the plant alone.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field, replace

import numpy as np
from scipy import optimize, stats

from .closed_loop import reference_signal
from .costs import ReturnSpec
from .errors import MixtuneError
from .estimate import ModelBasedCost, ModelFreeEstimate, model_based_cost, model_free_estimate
from .fusion import FusionGP, GPDesign
from .policies import Policy, SeedIntegrator
from .simulators import simulator_cost
from .sysid import ARX, PolynomialEstimator
from .sysid.base import clone as _clone

__all__ = [
    "Setting",
    "Experiment",
    "Record",
    "SplitData",
    "Recommendation",
    "Strategy",
    "FixedSplit",
    "BOPlant",
    "SafeSequential",
    "AUTO_SPLIT",
    "DEFAULT_DESIGN",
    "make_strategy",
    "strategy_names",
    "split_of",
    "training_points",
    "choose_theta",
]

#: The fusion design the strategies use unless told otherwise (measured best, README).
DEFAULT_DESIGN = GPDesign(warp="log", prior_mean="high", mf_variance="mean")

# purposes of the random streams derived from a strategy's seed
_PROPOSE, _MODELS, _QUERY_VARIANCE, _MODEL_NOISE = 0, 1, 2, 3
#: surrogates that take the model's curve for data about the plant: not chosen once the plant
#: contradicts the model (:meth:`SafeSequential.model_checks`)
_TRUSTING = ("data",)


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
    #: 'exact' measured better on the prototype (200 runs) and needs a linear policy; 'sample'
    #: runs each sampled model once with its own noise (any loop, an actuator's too).
    mb_noise: str = "exact"
    reference: float = 1.0
    input_std: float = 1.0
    #: a simulator the user already has (:mod:`mixtune.simulators`) as the model-based source,
    #: instead of identifying a model: no identification experiment is run, and its ``n_mc``
    #: sampled variants give the model-based cost curve
    simulator: object | None = None
    #: a static input nonlinearity the user knows, e.g. the actuator's limits
    #: (:class:`mixtune.plants.Saturation`): the model is identified from what the plant
    #: received, ``actuator(u)``, and its sampled models are simulated behind it (noise-free
    #: returns: ``mb_noise='none'``)
    actuator: object | None = None

    def __post_init__(self):
        if self.n_total < 0 or int(self.n_total) != self.n_total:
            raise MixtuneError(f"n_total={self.n_total} must be a non-negative integer")
        if self.n_mc < 2:
            raise MixtuneError(f"n_mc={self.n_mc} must be >= 2 to give a sample variance")
        box = self.box
        if box.shape[0] != self.policy.n_params:
            raise MixtuneError(
                f"Theta has {box.shape[0]} dimension(s) but the policy {self.policy.name} has "
                f"{self.policy.n_params} parameter(s) ({', '.join(self.policy.param_names)})"
            )
        if self.mb_noise not in ("exact", "none", "sample"):
            raise MixtuneError(f"mb_noise={self.mb_noise!r} must be 'exact', 'none' or 'sample'")
        if self.actuator is not None:
            if not callable(self.actuator):
                raise MixtuneError(f"actuator={self.actuator!r} must be callable, e.g. Saturation(-0.3, 0.3)")
            if self.mb_noise not in ("none", "sample"):
                raise MixtuneError("with an actuator the model-based return has no closed-form noise term: set "
                                   "mb_noise='none' (noise-free) or 'sample' (one noisy run per model)")
            if self.simulator is not None:
                raise MixtuneError("an actuator belongs in the simulator; do not set both")
        g = np.asarray(self.grid, dtype=float).reshape(-1, box.shape[0])
        if g.size == 0 or np.any(g < box[:, 0]) or np.any(g > box[:, 1]):
            raise MixtuneError(f"the model-based grid must be non-empty and inside Theta = {box.tolist()}")

    def _check(self) -> "Setting":
        """Validate what ``__post_init__`` cannot see cheaply: the estimator's orders."""
        if self.simulator is not None:
            return self
        o = self.estimator._validated_orders()
        if o.nb == 0 and getattr(self.estimator, "n", 0) in (0, None):
            raise MixtuneError("the model has no input parameters (nb = 0); set nb (or n for FIR) >= 1")
        return self

    @property
    def box(self) -> np.ndarray:
        """``Theta`` as a ``d x 2`` array of ``(low, high)`` rows."""
        b = np.atleast_2d(np.asarray(self.bounds, dtype=float))
        if b.shape[-1] != 2 or np.any(b[:, 1] <= b[:, 0]) or not np.all(np.isfinite(b)):
            raise MixtuneError(f"Theta bounds {self.bounds!r} must be finite (low, high) pairs with low < high")
        return b

    @property
    def max_queries(self) -> int:
        return self.n_total // self.spec.L

    def reference_signal(self) -> np.ndarray:
        return reference_signal(self.reference, self.spec.L)


@dataclass(frozen=True)
class Experiment:
    """What a strategy asks the plant to do.

    ``kind == 'identify'``: apply the input ``u`` (``n_samples``) open loop from rest.
    ``kind == 'query'``: run the policy with ``theta`` for ``n_samples = L`` steps
    from rest, following ``reference``. ``id`` is set once a study has stored it.
    """

    kind: str
    n_samples: int
    u: np.ndarray | None = None
    theta: np.ndarray | None = None
    reference: np.ndarray | None = None
    id: int | None = None

    def to_dict(self) -> dict:
        out = {"id": self.id, "kind": self.kind, "n_samples": int(self.n_samples)}
        if self.kind == "identify":
            out["u"] = np.asarray(self.u).tolist()
        else:
            out["theta"] = np.asarray(self.theta).tolist()
            out["reference"] = np.asarray(self.reference).tolist()
        return out


@dataclass(frozen=True)
class Record:
    """A told experiment: what was asked and what the plant returned."""

    id: int
    kind: str
    n_samples: int
    u: np.ndarray
    y: np.ndarray
    theta: np.ndarray | None = None
    reference: np.ndarray | None = None


@dataclass
class SplitData:
    """What a strategy learned from the plant: model-based and model-free points."""

    name: str
    n_mb: int
    mb: ModelBasedCost | None
    mf: list[ModelFreeEstimate]
    estimator: PolynomialEstimator | None = None


@dataclass
class Recommendation:
    """The deployed ``theta*``, its predicted cost and a 95 % band, with the fit behind them."""

    theta_star: np.ndarray
    predicted_cost: float
    band: tuple[float, float]
    gp: FusionGP
    data: SplitData
    #: what a strategy adds: the surrogate chosen, its scores, the safe set ...
    details: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        out = {"theta_star": self.theta_star.tolist(), "predicted_cost": float(self.predicted_cost),
               "band": [float(self.band[0]), float(self.band[1])]}
        for k in ("surrogate", "scores", "trust", "cost_limit", "safe_interval", "model_checks", "input_limits"):
            if k in self.details:
                out[k] = self.details[k]
        return out


def _join(a: ModelBasedCost, b: ModelBasedCost) -> ModelBasedCost:
    """Two model-based costs of the same sampled models at different thetas, as one."""
    return ModelBasedCost(theta=np.concatenate([a.theta, b.theta]), mean=np.concatenate([a.mean, b.mean]),
                          var=np.concatenate([a.var, b.var]), returns=np.concatenate([a.returns, b.returns], axis=1),
                          unstable_fraction=np.concatenate([a.unstable_fraction, b.unstable_fraction]),
                          open_loop_unstable_fraction=a.open_loop_unstable_fraction, noise=a.noise)


def training_points(data: SplitData, design: GPDesign):
    """``(theta, y, var)`` of the fusion GP from a strategy's data (``theta``: ``n x d``)."""
    th, y, v = [], [], []
    if data.mb is not None:
        th.append(data.mb.theta)
        y.append(data.mb.mean)
        v.append(data.mb.var)
    if data.mf:
        th.append(np.array([m.theta for m in data.mf]))
        y.append(np.array([m.mean for m in data.mf]))
        v.append(np.array([m.var_mean if design.mf_variance == "mean" else m.var_seed for m in data.mf]))
    return np.concatenate(th), np.concatenate(y), np.concatenate(v)


def choose_theta(data: SplitData, setting: Setting, design: GPDesign) -> FusionGP:
    """Fit the fusion GP to a strategy's points; its ``theta_star_`` is the deployed theta."""
    theta, y, var = training_points(data, design)
    if design.prior_mean == "model" and data.mb is None:
        design = replace(design, prior_mean="high")  # model-free: no model-based curve to use
    prior = None if data.mb is None else (data.mb.theta[:, 0], data.mb.mean)
    return FusionGP(setting.box, design).fit(theta, y, var, prior_points=prior)


class Strategy:
    """Base class of the sequential strategies.

    Parameters
    ----------
    setting : Setting
    design : GPDesign
        Fusion design of :meth:`recommend`.
    seed : int or numpy.random.SeedSequence
        Root of every random draw (identification inputs, query thetas, sampled models).
    """

    name = "strategy"

    def __init__(self, setting: Setting, design: GPDesign = DEFAULT_DESIGN, seed=0):
        self.setting = setting
        self.design = design
        self.seed = seed
        self._cache: dict = {}

    @property
    def mb_grid(self) -> np.ndarray:
        """Thetas of the model-based cost curve (the setting's grid)."""
        return self.setting.grid

    def _rng(self, *key: int) -> np.random.Generator:
        ss = self.seed if isinstance(self.seed, np.random.SeedSequence) else np.random.SeedSequence(self.seed)
        return np.random.default_rng(np.random.SeedSequence(ss.entropy, spawn_key=tuple(ss.spawn_key) + key))

    def propose(self, history: tuple[Record, ...], step: int, budget_left: int) -> Experiment | None:
        """The next experiment after ``history`` (``step``: experiments asked so far), or ``None``."""
        raise NotImplementedError  # pragma: no cover - abstract

    # ------------------------------------------------------------ shared pieces
    def _identification(self, step: int, n: int) -> Experiment:
        u = self.setting.input_std * self._rng(_PROPOSE, step).standard_normal(int(n))
        return Experiment("identify", int(n), u=u)

    def _query(self, theta) -> Experiment:
        s = self.setting
        theta = np.clip(np.asarray(theta, dtype=float).reshape(-1), s.box[:, 0], s.box[:, 1])
        return Experiment("query", s.spec.L, theta=theta, reference=s.reference_signal())

    def _uniform_query(self, step: int) -> Experiment:
        box = self.setting.box
        return self._query(self._rng(_PROPOSE, step).uniform(box[:, 0], box[:, 1]))

    def model_based(self, history) -> tuple[ModelBasedCost | None, PolynomialEstimator | None]:
        """Model posterior and model-based cost curve from the identification records (cached).

        The curve is evaluated on :attr:`mb_grid`; for ``d > 1`` it is then refined where the
        model puts the optimum (:meth:`_local_design`): a space-filling design of a few
        hundred points leaves the minimiser of a GP through them far from the minimiser of
        the model's cost (PID, d = 3: 8 % regret from 128 points, 0.9 % at a dense argmin).
        """
        s = self.setting
        if s.simulator is not None:
            key = ("mb", "simulator")
        else:
            ident = [r for r in history if r.kind == "identify"]
            if not ident:
                return None, None
            key = ("mb",) + tuple(r.id for r in ident)
        if key not in self._cache:
            if s.simulator is not None:
                at, est = self._simulator_costs, None
            else:
                # each record was run from rest: the estimator stacks their regressors
                est = _clone(s.estimator).fit([self._received(r.u) for r in ident], [r.y for r in ident])
                actuator, est = self._find_actuator(ident, est)
                self._cache[("actuator",) + key[1:]] = actuator
                samples = est.sample(s.n_mc, random_state=self._rng(_MODELS, len(ident)))
                self._cache[("samples",) + key[1:]] = (samples, est)
                noise_seed = self._rng(_MODEL_NOISE, len(ident)).integers(2**63)  # the same draw at every theta
                at = functools.partial(self._sampled_costs, samples, est.output_noise_variance_, actuator, noise_seed)
            mb = at(self.mb_grid)
            if s.box.shape[0] > 1:
                mb = self._local_design(mb, at)
            self._cache[key] = (mb, est)
            self._cache[("cost-at",) + key[1:]] = at
        return self._cache[key]

    def _find_actuator(self, ident, est):
        """The actuator in front of the model and the model fitted behind it: the declared one
        (``Setting.actuator``) here; :class:`SafeSequential` may find limits the user did not declare."""
        return self.setting.actuator, est

    def actuator(self, history):
        """The actuator the model of this history's identification records is simulated behind
        (declared, found, or ``None``)."""
        ident = tuple(r.id for r in history if r.kind == "identify")
        if not ident or self.setting.simulator is not None:
            return self.setting.actuator
        self.model_based(history)
        return self._cache[("actuator",) + ident]

    def _sampled_costs(self, samples, noise_variance, actuator, noise_seed, theta) -> ModelBasedCost:
        s = self.setting
        # a clipped loop has no closed-form noise term: behind a found actuator each model runs once with
        # its own noise (``noise='sample'``), so that its returns scatter as a query's do
        noise = s.mb_noise if actuator is None or actuator is s.actuator else "sample"
        return model_based_cost(samples, s.policy, theta, s.spec, s.reference_signal(), noise=noise,
                                noise_variance=noise_variance, actuator=actuator, random_state=noise_seed)

    def _received(self, u, actuator=None) -> np.ndarray:
        """What the plant received of the input ``u``: ``actuator(u)`` (default: the declared one)."""
        actuator = self.setting.actuator if actuator is None else actuator
        return u if actuator is None else np.asarray(actuator(u), dtype=float)

    def _simulator_costs(self, theta) -> ModelBasedCost:
        s = self.setting
        return simulator_cost(s.simulator, s.policy, theta, s.spec, s.reference_signal(), s.n_mc,
                              self._simulator_seed())

    #: local refinement of the model-based design for d > 1: rounds x (half-width as a share of
    #: Theta's sides); each round adds 2^(d + 3) Sobol points around the current minimiser
    LOCAL_ROUNDS = (0.125, 0.04)

    def _local_design(self, mb: ModelBasedCost, at) -> ModelBasedCost:
        from scipy.stats import qmc

        box = self.setting.box
        d = box.shape[0]
        width = box[:, 1] - box[:, 0]
        for r, share in enumerate(self.LOCAL_ROUNDS):
            gp = FusionGP(box, GPDesign(warp="log", prior_mean="high", mf_variance="mean"), n_grid=1024)
            gp.fit(mb.theta, np.maximum(mb.mean, 1e-300), mb.var)
            centre = np.asarray(gp.theta_star_, dtype=float)
            lo = np.clip(centre - share * width, box[:, 0], box[:, 1])
            hi = np.clip(centre + share * width, box[:, 0], box[:, 1])
            pts = lo + qmc.Sobol(d, seed=100 + r).random_base2(d + 3) * (hi - lo)
            mb = _join(mb, at(pts))
        return mb

    def model_returns(self, history, theta) -> np.ndarray | None:
        """The sampled models' returns at other thetas (``M x n``; the same models as
        :meth:`model_based`'s curve), or ``None`` without a model."""
        mb, _ = self.model_based(history)
        if mb is None:
            return None
        s = self.setting
        key = ("cost-at", "simulator") if s.simulator is not None else \
            ("cost-at",) + tuple(r.id for r in history if r.kind == "identify")
        return self._cache[key](theta).returns

    def _simulator_seed(self) -> int:
        """One seed for every call of the simulator: the same variants at every theta."""
        return int(self._rng(_MODELS, 0).integers(2**63 - 1))

    def model_free(self, history) -> list[ModelFreeEstimate]:
        """Model-free estimate (5.36) of every told query."""
        spec = self.setting.spec
        return [model_free_estimate(spec.stage_costs(r.y, r.u, r.reference), spec, r.theta)
                for r in history if r.kind == "query"]

    def evidence(self, history, use_model: bool = True) -> SplitData:
        mb, est = self.model_based(history) if use_model else (None, None)
        n_mb = sum(r.n_samples for r in history if r.kind == "identify")
        return SplitData(name=self.name, n_mb=n_mb, mb=mb, mf=self.model_free(history), estimator=est)

    def recommend(self, history, design: GPDesign | None = None) -> Recommendation | None:
        """``theta*`` from the told history (``None`` before any data)."""
        data = self.evidence(history)
        if data.mb is None and not data.mf:
            return None
        design = self.design if design is None else design
        ids = tuple(r.id for r in history)
        key = ("gp", design) + ids
        if key not in self._cache:
            # keep the fits of other designs on the same history; drop those of older histories
            self._cache = {k: v for k, v in self._cache.items() if k[0] != "gp" or k[2:] == ids}
            self._cache[key] = choose_theta(data, self.setting, design)
        gp = self._cache[key]
        return _recommendation(gp, data)


def _recommendation(gp: FusionGP, data: SplitData) -> Recommendation:
    th = np.asarray(gp.theta_star_, dtype=float).reshape(1, -1)
    m, v = gp.predict(th, warped=True)
    sd = float(np.sqrt(max(v[0], 0.0)))
    lo, hi = m[0] - 1.96 * sd, m[0] + 1.96 * sd
    if gp.design.warp == "log":
        pred, band = float(np.exp(m[0])), (float(np.exp(lo)), float(np.exp(hi)))
    else:
        pred, band = float(m[0]), (float(lo), float(hi))
    return Recommendation(theta_star=th[0], predicted_cost=pred, band=band, gp=gp, data=data)


class FixedSplit(Strategy):
    """``N_mb`` white-noise identification samples, then ``k`` queries uniform in ``Theta``.

    ``k = 0`` is the model-based strategy, ``N_mb = 0`` the model-free one.
    By default ``N_mb = N_tot - k L`` (0 when ``k`` is the largest that fits).
    """

    def __init__(self, setting: Setting, n_queries: int, n_mb: int | None = None,
                 design: GPDesign = DEFAULT_DESIGN, seed=0):
        super().__init__(setting, design, seed)
        k, m, L = int(n_queries), setting.max_queries, setting.spec.L
        if not 0 <= k <= m:
            raise MixtuneError(f"{k} queries of L={L} samples do not fit a budget of {setting.n_total}; "
                               f"use at most {m} queries or raise the budget")
        if n_mb is None:
            n_mb = setting.n_total - k * L if k < m and setting.simulator is None else 0
        if setting.simulator is not None and n_mb:
            raise MixtuneError("with a simulator as the model nothing is identified; leave N_mb at 0")
        if n_mb < 0 or n_mb + k * L > setting.n_total:
            raise MixtuneError(f"N_mb = {n_mb} plus {k} queries of {L} exceed the budget of {setting.n_total}")
        self.n_queries, self.n_mb = k, int(n_mb)

    @property
    def name(self) -> str:
        if self.n_queries == 0:
            return "model-based"
        if self.n_mb == 0 and self.setting.simulator is None:
            return "model-free"
        return f"mixed-{self.n_queries}"

    def propose(self, history, step, budget_left):
        if self.n_mb > 0 and not any(r.kind == "identify" for r in history):
            return self._identification(step, self.n_mb)
        if sum(r.kind == "query" for r in history) < self.n_queries:
            return self._uniform_query(step)
        return None


class BOPlant(Strategy):
    """Bayesian optimisation on the plant alone: LogEI on the fusion GP of model-free points.

    The first query is uniform in ``Theta``; each later one maximises BoTorch's
    ``LogExpectedImprovement`` (minimisation, ``best_f`` the smallest posterior
    mean at the queried points) over a dense grid, until the budget is spent.
    """

    name = "bo-plant"

    def __init__(self, setting: Setting, design: GPDesign = DEFAULT_DESIGN, seed=0, n_grid: int = 501):
        super().__init__(setting, design, seed)
        self.n_grid = n_grid

    def evidence(self, history, use_model: bool = False) -> SplitData:
        return super().evidence(history, use_model=False)

    def propose(self, history, step, budget_left):
        if budget_left < self.setting.spec.L:
            return None
        if not any(r.kind == "query" for r in history):
            return self._uniform_query(step)
        return self._query(next_query(self.recommend(history).gp, self.n_grid))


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


#: Identification share of the ``auto`` strategy: ``N_mb`` is ``AUTO_SPLIT * N_tot`` rounded
#: up to whole query lengths ``L``, the rest goes to queries (200 = 50 + 3 x 50 on the
#: prototype; measured against 100 + 2 x 50, README "When the model is wrong").
AUTO_SPLIT = 0.25

#: The adaptive split identifies the rest of the budget only if the model reproduces its own
#: identification data this well (simulation residual sd / output sd) and the queries so far
#: do not contradict it (:func:`mixtune.surrogates.model_check`).
ADAPTIVE_MISFIT = 0.2

#: The flexible model whose innovation variance is the noise floor of :meth:`SafeSequential._misfit`
#: (its delay ``nk`` that of the setting's estimator).
NOISE_REFERENCE = ARX(na=10, nb=10, nk=1, kernel="tc")

#: With ``find_limits``, a search for actuator limits on the first identification record that
#: gains more than this many nats of log marginal likelihood over the linear model (a Bayes
#: factor of about 4.5; the limits are kept at 3) asks for a second record before the first
#: query. 150 records of 50 samples each: 93 % of the saturation case's (std 0.3) gain more,
#: 1.3 % of the ARX(2,2) case's (the prototype's are not searched: its misfit is <= 0.2).
SUGGESTIVE_EVIDENCE = 1.5


class SafeSequential(Strategy):
    """Identify, then query one theta at a time where the acquisition says, inside the safe set.

    After the identification experiment (``n_mb`` samples; 0 for none, and none
    with a simulator) the model-based cost is computed on ``n_candidates``
    thetas (the candidates of the acquisition and of the safe set; for ``d > 1``
    a Sobol design refined around the model's optimum). With
    ``split='adaptive'`` (the default) the budget left after the first query goes
    to one more identification record when the model reproduces its own data
    (misfit <= :data:`ADAPTIVE_MISFIT`) and the queries do not contradict it
    (:meth:`model_checks` at ``check_level``); otherwise, and
    with ``split='fixed'``, to queries. Before each query every surrogate of
    ``surrogates`` is scored by the prequential density of the queries so far
    and the best is refitted (:func:`mixtune.surrogates.select`); the first
    query goes where the model puts the optimum, each later one maximises the
    acquisition over the safe set (:mod:`mixtune.acquisition`). The acquisition
    uses the ``discrepancy`` surrogate, which keeps the model's error bars; the
    safe set a discrepancy GP whose amplitude counts how the discrepancy varies
    between the queries, not its level (``guard='shape'``; ``'total'``: the
    acquisition's GP, whose amplitude counts the level too). ``theta*`` is the
    minimiser of the selected surrogate's predicted plant cost over the safe set;
    for ``d > 1`` queries and ``theta*`` are refined by gradients and checked for
    safety again at the refined point.

    ``check='trajectory'`` (the default) also judges the model by the queries' outputs
    (:func:`mixtune.sysid.simulation_check` and :func:`mixtune.sysid.gain_check`,
    combined with the cost check by Fisher's method, :meth:`model_checks`); ``'cost'``
    by their costs alone. When the plant contradicts the model (once contradicted, it
    stays so), the adaptive split queries and ``theta*`` is never taken from ``data``.
    The outputs' noise variance is the larger of the estimator's simulation residual and
    innovation variance (``check_noise='larger'``) or the simulation residual alone
    (``'residual'``, sharper and with about 4x the false alarms of a right 50-sample model).

    With ``find_limits`` (the default), no declared actuator and a linear model that
    misses its own identification data, actuator limits are searched for by the marginal
    likelihood (:func:`mixtune.sysid.find_input_saturation`) and, when found, used as if
    declared (reported as ``input_limits`` in the recommendation's details; its sampled
    models then run once each with their own noise, ``mb_noise='sample'``). When the first
    record's evidence is suggestive but not conclusive, a second record is identified
    before the first query (:data:`SUGGESTIVE_EVIDENCE`).

    Each query's variance is floored by the spread of one noisy run's return under the
    identified model (``query_variance='model'``, the default, when the model
    reproduces its data; :meth:`_query_variances`); ``'own'`` keeps the query's own
    estimate (5.36), which misses the run-to-run scatter.
    """

    @staticmethod
    def default_n_mb(n_total: int, L: int) -> int:
        """``AUTO_SPLIT * N_tot`` rounded up to whole queries; all of it when not even two queries fit."""
        n = int(n_total)
        if n < 2 * L:
            return n
        return n - max(1, int(np.floor((1 - AUTO_SPLIT) * n / L + 1e-9))) * L

    def __init__(self, setting: Setting, n_mb: int | None = None, surrogates=None,
                 acquisition: str = "lcb", safety=None, n_candidates: int = 101, seed=0, name: str = "auto",
                 selection: str = "prequential", split: str = "adaptive", check_level: float = 0.05,
                 guard: str = "shape", check: str = "trajectory", check_noise: str = "larger",
                 query_variance: str = "model", find_limits: bool = True):
        from .acquisition import ACQUISITIONS, Safety
        from .surrogates import SURROGATES

        super().__init__(setting, DEFAULT_DESIGN, seed)
        L, n = setting.spec.L, setting.n_total
        if setting.simulator is not None:
            if n_mb:
                raise MixtuneError("with a simulator as the model nothing is identified; leave N_mb at 0")
            n_mb = 0
        for option, value, choices in (("split", split, ("fixed", "adaptive")), ("guard", guard, ("shape", "total")),
                                       ("check", check, ("trajectory", "cost")),
                                       ("check_noise", check_noise, ("larger", "residual")),
                                       ("query_variance", query_variance, ("model", "own"))):
            if value not in choices:
                raise MixtuneError(f"{option}={value!r} must be {choices[0]!r} or {choices[1]!r}")
            setattr(self, option, value)
        if not 0 < check_level < 1:
            raise MixtuneError(f"check_level={check_level} must lie in (0, 1)")
        self.check_level = float(check_level)
        if n_mb is None:
            n_mb = self.default_n_mb(n, L)
        n_mb = int(n_mb)
        if not 0 <= n_mb <= n:
            raise MixtuneError(f"N_mb = {n_mb} must lie between 0 and the budget {n}")
        self.n_mb = n_mb
        self.n_queries = (n - n_mb) // L
        if surrogates is None:
            surrogates = ("data", "discrepancy", "cokriging")
        unknown = [c for c in surrogates if c not in SURROGATES]
        if unknown or not surrogates:
            raise MixtuneError(f"unknown surrogate(s) {unknown}; choose from {', '.join(SURROGATES)}")
        if acquisition not in ACQUISITIONS:
            raise MixtuneError(f"unknown acquisition {acquisition!r}; choose from {', '.join(ACQUISITIONS)}")
        if setting.box.shape[0] != 1 and "posterior" in surrogates:
            raise MixtuneError("the 'posterior' surrogate needs a scalar theta; drop it from the surrogates for d > 1")
        self.surrogates = tuple(surrogates)
        self.acquisition = acquisition
        self.safety = Safety() if safety is None else safety
        self.safety.theta0(setting.box)  # validate now, not at the first query
        self.n_candidates = int(n_candidates)
        if selection not in ("check", "prequential"):
            raise MixtuneError(f"selection={selection!r} must be 'check' or 'prequential'")
        self.selection = selection
        self.find_limits = bool(find_limits)
        self._name = name

    @property
    def name(self) -> str:
        return self._name

    @property
    def mb_grid(self) -> np.ndarray:
        box = self.setting.box
        if box.shape[0] == 1:
            return np.linspace(box[0, 0], box[0, 1], self.n_candidates)[:, None]
        from scipy.stats import qmc

        m = int(np.ceil(np.log2(max(self.n_candidates, 2))))  # a Sobol design of 2^m points
        return box[:, 0] + qmc.Sobol(box.shape[0], seed=0).random_base2(m) * (box[:, 1] - box[:, 0])

    def _state(self, history):
        """Surrogate, scores, safe set and limit for the told history (cached per history)."""
        from .acquisition import cost_limit, safe_set
        from .surrogates import SourceData, fit_surrogate, select

        ids = tuple(r.id for r in history)
        key = ("state",) + ids
        if key in self._cache:
            return self._cache[key]
        data = self.evidence(history)
        mb, mf = data.mb, data.mf
        if mb is None and not mf:
            return None
        q_theta = np.array([e.theta for e in mf]).reshape(len(mf), self.setting.box.shape[0])
        misfit = self._misfit(history, data)
        sd = SourceData.from_costs(
            self.setting.box,
            None if mb is None else mb.theta, None if mb is None else np.maximum(mb.mean, 1e-300),
            None if mb is None else mb.var,
            q_theta, [e.mean for e in mf], self._query_variances(history, mb, mf, q_theta, data.estimator, misfit),
            misfit=misfit,
            mb_returns=None if mb is None else np.maximum(mb.returns, 1e-300),
        )
        ident = tuple(r.id for r in history if r.kind == "identify")
        qids = tuple(r.id for r in history if r.kind == "query")
        fits = _PrefixFits(self._cache, ident, qids)
        candidates = self.surrogates
        if self.check == "trajectory" and sd.n_queries and self._model_rejected(history, sd):
            # the plant contradicts the model: no surrogate that takes its curve for plant data
            candidates = tuple(c for c in candidates if c not in _TRUSTING) or candidates
        surrogate, scores = select(sd, candidates, fits, prefer=candidates[0], rule=self.selection)
        # where to query is decided by the surrogate that trusts the model no more than its prior
        # allows (``guard``), whether it is safe by the shape guard (``safe_guard``)
        guard = safe_guard = surrogate
        if mb is not None:
            for name in ("discrepancy", "guard") if self.guard == "shape" else ("discrepancy",):
                if (name, sd.n_queries) not in fits:
                    fits[(name, sd.n_queries)] = fit_surrogate(name, sd)
            guard = fits[("discrepancy", sd.n_queries)]
            safe_guard = fits[("guard" if self.guard == "shape" else "discrepancy", sd.n_queries)]
        cand = self.mb_grid if mb is None else mb.theta  # with the locally refined points for d > 1
        limit = cost_limit(self.safety, self.setting.box, None if mb is None else mb.theta,
                           None if mb is None else mb.mean)
        safe = safe_set(cand, safe_guard, self.safety, limit, mb)
        state = (data, surrogate, scores, safe, guard, sd)
        self._cache = {k: v for k, v in self._cache.items() if k[0] not in ("state", "theta*")}
        self._cache[key] = state
        return state

    def _find_actuator(self, ident, est):
        """With ``find_limits``, no declared actuator and a linear model that misses its own
        identification data (misfit > :data:`ADAPTIVE_MISFIT`), look for actuator limits
        (:func:`mixtune.sysid.find_input_saturation`); when the evidence finds them, the model
        is refitted behind them and they are used as if declared."""
        from .plants import Saturation
        from .sysid import find_input_saturation

        s = self.setting
        if not self.find_limits or s.actuator is not None or est.log_marginal_likelihood_ is None:
            return s.actuator, est
        if _misfit_of(est, ident) <= ADAPTIVE_MISFIT:
            return None, est
        found = find_input_saturation(s.estimator, [r.u for r in ident], [r.y for r in ident])
        self._cache[("search",) + tuple(r.id for r in ident)] = found
        if found.limits is None:
            return None, est
        return Saturation(*found.limits), found.estimator  # fitted behind the limits by the search

    def _wants_another_record(self, history) -> bool:
        """With ``find_limits``, whether the first identification record's search for actuator
        limits gained more than :data:`SUGGESTIVE_EVIDENCE` nats over the linear model: then a
        second record of ``n_mb`` samples is identified before the first query (on the saturation
        case, 50 samples find the limits in 80 % of runs, within 0.09 rms; 100 in all, within 0.05)."""
        ident = tuple(r.id for r in history if r.kind == "identify")
        if not self.find_limits or len(ident) != 1 or self.setting.actuator is not None:
            return False
        self.model_based(history)  # runs the search when the linear model misses its data
        found = self._cache.get(("search",) + ident)
        return found is not None and found.log_evidence_gain > SUGGESTIVE_EVIDENCE

    def model_checks(self, history, sd=None) -> dict:
        """What the plant's data say of the model: the identification misfit, the cost check
        (:func:`mixtune.surrogates.model_check`: the queries' costs against the sampled models')
        the simulation check (:func:`mixtune.sysid.simulation_check`: the queries' outputs
        against the sampled models' outputs on the same inputs), the gain check
        (:func:`mixtune.sysid.gain_check`: the relative gain error ``gain`` those outputs
        show, and its ``gain_p``) and Fisher's combination ``p`` of the three p-values;
        ``{}`` without an identified model or before a query."""
        from .surrogates import model_check
        from .sysid.validation import chi_square_of, gain_of, predictive

        ident = tuple(r.id for r in history if r.kind == "identify")
        queries = [r for r in history if r.kind == "query"]
        key = ("checks", ident, tuple(r.id for r in queries))
        if key not in self._cache:
            out = {}
            if ident and queries:
                self.model_based(history)  # the sampled models, if this strategy has not drawn them yet
            if ident and queries and ("samples",) + ident in self._cache:
                sd = self._state(history)[5] if sd is None else sd
                samples, est = self._cache[("samples",) + ident]
                # the in-sample simulation residual underestimates the noise of a small record (50
                # samples: 22 % false alarms on a right model, 8 % with the larger of the two)
                noise_variance = _larger_noise(est) if self.check_noise == "larger" else est.output_noise_variance_
                actuator = self.actuator(history)
                records = [(self._received(r.u, actuator), r.y) for r in queries]
                pred = list(predictive(samples, records, noise_variance))  # the models simulated once for both
                gain, _, gain_p = gain_of(pred)
                out = {"misfit": sd.misfit, "cost_p": model_check(sd)[2], "simulation_p": chi_square_of(pred)[2],
                       "gain": gain, "gain_p": gain_p}
                # Fisher's combination (they use the same runs, so it errs towards rejecting)
                ps = [out[k] for k in ("cost_p", "simulation_p", "gain_p")]
                fisher = -2.0 * float(np.sum(np.log(np.maximum(ps, 1e-300))))
                out["p"] = float(stats.chi2.sf(fisher, 2 * len(ps)))
            self._cache[key] = out
        return self._cache[key]

    def _model_rejected(self, history, sd=None) -> bool:
        """Whether the plant has contradicted the model at any query so far: once rejected, a
        model stays rejected (a later check that passes does not undo what an earlier one saw,
        and the adaptive split does not go back to identification after it queried instead)."""
        ends = [i + 1 for i, r in enumerate(history) if r.kind == "query"]
        return any(self._rejected_at(history[:e], sd if e == len(history) else None) for e in ends)

    def _rejected_at(self, history, sd=None) -> bool:
        """Whether the checks of this history alone reject the model (cached per history)."""
        from .surrogates import model_check

        key = ("rejected",) + tuple(r.id for r in history)
        if key not in self._cache:
            if not any(r.kind == "identify" for r in history):
                self._cache[key] = False
            else:
                sd = self._state(history)[5] if sd is None else sd
                if self.check == "trajectory":
                    c = self.model_checks(history, sd)
                    self._cache[key] = bool(c) and (c["misfit"] > ADAPTIVE_MISFIT or c["p"] < self.check_level)
                else:
                    self._cache[key] = sd.misfit > ADAPTIVE_MISFIT or model_check(sd)[2] < self.check_level
        return self._cache[key]

    def _query_variances(self, history, mb, mf, q_theta, est=None, misfit: float = 0.0) -> np.ndarray:
        """The variance of each query's return: its own estimate (5.36), and with a simulator
        at least the spread of the simulator's episodes at that theta.

        One run's windows share its initial state, so (5.36) misses the scatter from one
        run to the next (on the cart-pole it is 10-30x too small; on the prototype at
        theta = 0.13, 0.021 against 0.038 in ``log J``); a simulator's sampled episodes show
        that scatter (with the parameter uncertainty on top: a conservative floor). An
        identified model's returns are expectations over the noise; with
        ``query_variance='model'`` the floor is the spread of one noisy run's return under
        the identified model (:meth:`_model_run_variance`), when the model reproduces its
        own data (misfit <= :data:`ADAPTIVE_MISFIT`: a biased model's residual is model
        error, not noise)."""
        var = np.array([e.var_mean for e in mf], dtype=float)
        if mb is None or not mf:
            return var
        if mb.noise != "simulator":
            if self.query_variance == "model" and est is not None and misfit <= ADAPTIVE_MISFIT:
                return np.maximum(var, self._model_run_variance(est, q_theta, self.actuator(history)))
            return var
        r = self.model_returns(history, q_theta)
        return np.maximum(var, r.var(axis=0, ddof=1))

    #: noisy runs of the identified model per query for the ``query_variance='model'`` floor
    QUERY_VARIANCE_RUNS = 200

    def _model_run_variance(self, est, q_theta, actuator=None) -> np.ndarray:
        """Variance of one run's return at each theta: :attr:`QUERY_VARIANCE_RUNS` runs of the
        identified (posterior mean) model, with white output noise of the larger of its
        simulation residual and innovation variance, through the same loop and cost."""
        from .closed_loop import simulate

        s = self.setting
        num, den = est.input_polynomials()
        sd = np.sqrt(_larger_noise(est))
        rng = self._rng(_QUERY_VARIANCE, 0)  # the same draws for every history
        e = sd * rng.standard_normal((self.QUERY_VARIANCE_RUNS, q_theta.shape[0], s.spec.L))
        tr = simulate(num, den, s.policy, q_theta, s.spec.L, s.reference_signal(), noise=e, actuator=actuator)
        with np.errstate(over="ignore", invalid="ignore"):
            r = s.spec.returns(s.spec.stage_costs(tr.y, tr.u, tr.r))
        return np.nan_to_num(r.var(axis=0, ddof=1), nan=0.0, posinf=0.0)

    def _misfit(self, history, data: SplitData) -> float:
        """The model's error on its identification data beyond the noise: the simulation
        residual variance less a flexible model's noise estimate (:data:`NOISE_REFERENCE`
        fitted to the same records, behind the actuator in use), over the output variance,
        as an sd ratio (0 without a model; cached per identification).

        The plain residual ratio (:func:`_misfit_of`) counts the noise as model error: on the
        saturation case's clipped, low-output records (std 0.3 input) a model behind the true
        limits has a median ratio of 0.26, above :data:`ADAPTIVE_MISFIT`, for a noise floor of
        0.21; with the floor taken out its median is 0 (ARX(2,2) case: 1.0 either way)."""
        if data.estimator is None:
            return 0.0
        ident = [r for r in history if r.kind == "identify"]
        key = ("misfit",) + tuple(r.id for r in ident)
        if key not in self._cache:
            est = data.estimator
            params = {**NOISE_REFERENCE.get_params(), "nk": getattr(self.setting.estimator, "nk", 1)}
            # the setting's own estimator is often the reference, fitted to the same inputs already
            if type(est) is type(NOISE_REFERENCE) and est.get_params() == params:
                ref = est
            else:
                actuator = self.actuator(history)
                ref = _clone(NOISE_REFERENCE, **params).fit([self._received(r.u, actuator) for r in ident],
                                                            [r.y for r in ident])
            self._cache[key] = _misfit_of(est, ident, noise_variance=ref.noise_variance_)
        return self._cache[key]

    def propose(self, history, step, budget_left):
        from .acquisition import propose, refine_safely

        n_ident = sum(r.kind == "identify" for r in history)
        if self.n_mb > 0 and n_ident == 0:
            return self._identification(step, self.n_mb)
        n_done = sum(r.kind == "query" for r in history)
        if n_done == 0 and budget_left - self.n_mb >= self.setting.spec.L and self._wants_another_record(history):
            return self._identification(step, self.n_mb)  # the actuator's limits need more data
        first_query = next((i for i, r in enumerate(history) if r.kind == "query"), len(history))
        n_first = sum(r.kind == "identify" for r in history[:first_query])  # identified before querying
        if n_ident > n_first:  # the adaptive split spent the rest on identification
            return None
        if self.split == "adaptive" and n_ident >= 1 and n_done >= 1 and budget_left > 0:
            if not self._model_rejected(history, self._state(history)[5]):
                # the queries confirm the model: more data sharpens it more than another query would
                return self._identification(step, budget_left)
        if n_done >= self.n_queries or budget_left < self.setting.spec.L:
            return None
        state = self._state(history)
        if state is None:  # model-free, nothing told yet: start at the declared safe theta
            return self._query(self.safety.theta0(self.setting.box))
        data, surrogate, _, safe, guard, sd = state
        if n_done == 0:
            return self._query(self._theta_star(history, state))  # where the model puts the optimum
        mb_mean = None if data.mb is None else data.mb.mean
        # where to learn is decided with the model's error bars (the discrepancy surrogate): a
        # surrogate that trusts the model has none, and would ask for the same theta again
        theta = propose(guard, safe.theta, safe.mask, kind=self.acquisition, rng=self._rng(_PROPOSE, step),
                        mb_mean=mb_mean)
        if self.setting.box.shape[0] > 1 and self.acquisition in ("lcb", "logei"):
            best = float(guard.predict_log(guard.data.q_theta)[0].min())
            refined = refine_safely(guard, safe.guard, safe, self.safety, self._returns_at(history), kind=self.acquisition,
                                    best_log=best)
            theta = theta if refined is None else refined
        return self._query(theta)

    def _returns_at(self, history):
        return None if self.model_based(history)[0] is None else (lambda th: self.model_returns(history, th))

    def _theta_star(self, history, state):
        """The minimiser of the predicted plant cost over the safe set (in ``d > 1`` refined by
        gradients from the best safe candidates, and checked for safety again); cached per history,
        for the first query and the recommendation alike."""
        key = ("theta*",) + tuple(r.id for r in history)
        if key not in self._cache:
            self._cache[key] = self._refined_theta_star(history, state[1], state[3])
        return self._cache[key]

    def _refined_theta_star(self, history, surrogate, safe):
        from .acquisition import check_points, choose, refine_safely

        th = choose(surrogate, safe.theta, safe.mask)
        if surrogate.task is not None:
            return th
        if self.setting.box.shape[0] == 1:
            # between the candidates' neighbours: their spacing (0.005 on the prototype) alone costs
            # up to 0.08 % regret at the prototype's optimum
            box = self.setting.box[0]
            step = (box[1] - box[0]) / max(self.n_candidates - 1, 1)
            lo, hi = max(box[0], th[0] - step), min(box[1], th[0] + step)
            res = optimize.minimize_scalar(lambda t: surrogate.predict_log(np.array([[t]]))[0][0], bounds=(lo, hi),
                                           method="bounded", options={"xatol": 1e-4 * step})
            cand = np.array([res.x])
            if surrogate.predict_log(cand[None, :])[0][0] >= surrogate.predict_log(th[None, :])[0][0]:
                return th
            returns_at = self._returns_at(history)
            ok = check_points(cand[None, :], safe.guard, self.safety, safe.limit,
                              None if returns_at is None else returns_at(cand[None, :]))[0]
            return cand if ok[0] else th
        refined = refine_safely(surrogate, safe.guard, safe, self.safety, self._returns_at(history), kind="mean")
        if refined is None or surrogate.predict_log(refined[None, :])[0][0] > surrogate.predict_log(th[None, :])[0][0]:
            return th
        return refined

    def recommend(self, history, design: GPDesign | None = None) -> Recommendation | None:
        if design is not None:  # the thesis's fusion on the same data, for comparison
            return super().recommend(history, design)

        state = self._state(history)
        if state is None:
            return None
        data, surrogate, scores, safe, guard, _ = state
        th = self._theta_star(history, state)
        m, v = surrogate.predict_log(th[None, :])
        sd = float(np.sqrt(v[0]))
        details = {"surrogate": surrogate.name, "scores": {k: float(x) for k, x in scores.items()},
                   "trust": dict(surrogate.params), "cost_limit": safe.limit,
                   "safe_interval": safe.interval(), "safe_set": safe, "surrogate_object": surrogate,
                   "model_checks": self.model_checks(history)}
        actuator = self.actuator(history)
        if actuator is not None and actuator is not self.setting.actuator:  # limits found, not declared
            # an open side is null, not JSON's non-standard Infinity
            details["input_limits"] = [float(x) if np.isfinite(x) else None for x in (actuator.low, actuator.high)]
        return Recommendation(theta_star=th, predicted_cost=float(np.exp(m[0])),
                              band=(float(np.exp(m[0] - 1.96 * sd)), float(np.exp(m[0] + 1.96 * sd))),
                              gp=surrogate, data=data, details=details)


def _misfit_of(est, ident, noise_variance: float = 0.0) -> float:
    """Simulation residual sd of a fitted estimator over the output sd of its identification
    records (0 for constant outputs); with ``noise_variance``, of the residual beyond it."""
    vy = float(np.var(np.concatenate([r.y for r in ident])))
    excess = max(est.output_noise_variance_ - noise_variance, 0.0)
    return float(np.sqrt(excess / vy)) if vy > 0 else 0.0


def _larger_noise(est) -> float:
    """The larger of an estimator's two noise estimates: its in-sample simulation residual
    (too small for a short record) and its innovation variance."""
    return max(est.output_noise_variance_, est.noise_variance_)


class _PrefixFits:
    """The ``(name, n)`` -> fit mapping of :func:`mixtune.surrogates.select`, stored in a
    strategy's cache under the identification and the first ``n`` query ids."""

    def __init__(self, cache: dict, ident: tuple, qids: tuple):
        self.cache, self.ident, self.qids = cache, ident, qids

    def _key(self, k):
        name, n = k
        return ("fit", name, self.ident, self.qids[:n])

    def __contains__(self, k):
        return self._key(k) in self.cache

    def __getitem__(self, k):
        return self.cache[self._key(k)]

    def __setitem__(self, k, v):
        self.cache[self._key(k)] = v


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
    elif name.startswith("mixed-") and name[6:].isdigit():
        k = int(name[6:])
    else:
        raise MixtuneError(f"unknown strategy {name!r}; choose from {', '.join(strategy_names(setting))}")
    if not 0 <= k <= m:
        raise MixtuneError(f"{name}: {k} queries of L={setting.spec.L} do not fit a budget of {setting.n_total}")
    n_mb = setting.n_total - k * setting.spec.L if k < m else 0
    return n_mb, k


def make_strategy(name: str, setting: Setting, design: GPDesign = DEFAULT_DESIGN, seed=0) -> Strategy:
    """A strategy by name: ``auto``, ``model-based``, ``mixed-K``, ``model-free`` or ``bo-plant``."""
    if name == "bo-plant":
        return BOPlant(setting, design, seed)
    if name == "auto":
        return SafeSequential(setting, seed=seed)
    n_mb, k = split_of(name, setting)
    return FixedSplit(setting, k, n_mb, design, seed)
