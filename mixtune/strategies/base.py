"""The interface every strategy shares, and the thesis's fusion of its points.

A strategy looks at the history of a study (the experiments told so far) and proposes
the next experiment -- an identification input of ``N`` samples or a ``theta`` to run
in closed loop for ``L`` samples -- or ``None`` when it has spent what it planned. Its
recommendation ``theta*`` is computed from the same history. A strategy keeps no state
of its own besides memos of what it derived from a history, and every random draw is
derived from its seed and the step number, so a study resumed from its store continues
exactly where it stopped.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from enum import IntEnum

import numpy as np

from ..asktell import Experiment, History, Kind, Recommendation, Record
from ..errors import MixtuneError
from ..estimate import ModelBasedCost, ModelFreeEstimate, model_free_estimate
from ..evidence import ModelEvidence
from ..fusion import LOG_DESIGN, FusionGP, GPDesign
from ..problem import TuningProblem
from ..sysid import PolynomialEstimator

__all__ = ["Strategy", "Evidence", "DEFAULT_DESIGN", "Stream", "training_points", "choose_theta"]

#: The fusion design the strategies use unless told otherwise (measured best on the prototype).
DEFAULT_DESIGN = LOG_DESIGN


class Stream(IntEnum):
    """Purposes of the random streams derived from a strategy's seed."""

    PROPOSE = 0
    MODELS = 1
    QUERY_VARIANCE = 2
    MODEL_NOISE = 3


@dataclass
class Evidence:
    """What a strategy learned from the plant: the model-based curve and the model-free points."""

    name: str
    n_mb: int
    mb: ModelBasedCost | None
    mf: list[ModelFreeEstimate]
    estimator: PolynomialEstimator | None = None


def training_points(data: Evidence, design: GPDesign):
    """``(theta, y, var)`` of the fusion GP from a strategy's evidence (``theta``: ``n x d``)."""
    th, y, v = [], [], []
    if data.mb is not None:
        th.append(data.mb.theta)
        y.append(data.mb.mean)
        v.append(data.mb.var)
    if data.mf:
        th.append(np.array([m.theta for m in data.mf]))
        y.append(np.array([m.mean for m in data.mf]))
        v.append(np.array([m.var_mean if design.mf_variance == "mean" else m.var_thesis for m in data.mf]))
    return np.concatenate(th), np.concatenate(y), np.concatenate(v)


def choose_theta(data: Evidence, problem: TuningProblem, design: GPDesign) -> FusionGP:
    """Fit the fusion GP to a strategy's points; its ``theta_star_`` is the deployed theta."""
    theta, y, var = training_points(data, design)
    if design.prior_mean == "model" and data.mb is None:
        design = replace(design, prior_mean="high")  # model-free: no model-based curve to use
    prior = None if data.mb is None else (data.mb.theta[:, 0], data.mb.mean)
    return FusionGP(problem.box, design).fit(theta, y, var, prior_points=prior)


def fusion_recommendation(gp: FusionGP, data: Evidence, spread: float = 0.0) -> Recommendation:
    """``theta*`` of a fitted fusion GP with its predicted cost and 95 % band.

    The fusion takes the model-based points for independent observations, so its posterior at
    ``theta*`` averages the models' spread away, although every point comes from the same sampled
    models; ``spread`` (:meth:`ModelEvidence.spread_at <mixtune.evidence.ModelEvidence.spread_at>`
    ``theta*``) is added to the band's variance (in the fitted scale) to keep the model's own
    uncertainty in it."""
    th = np.asarray(gp.theta_star_, dtype=float).reshape(1, -1)
    m, v = gp.predict(th, warped=True)
    if gp.design.warp != "log" and spread:
        spread = spread * float(np.exp(m[0])) ** 2  # delta method back to the raw scale
    sd = float(np.sqrt(max(v[0] + spread, 0.0)))
    lo, hi = m[0] - 1.96 * sd, m[0] + 1.96 * sd
    if gp.design.warp == "log":
        pred, band = float(np.exp(m[0])), (float(np.exp(lo)), float(np.exp(hi)))
    else:
        pred, band = float(m[0]), (float(lo), float(hi))
    return Recommendation(theta_star=th[0], predicted_cost=pred, band=band, surrogate=gp, evidence=data,
                          fit_warning=getattr(gp, "fit_warning_", None))


class Strategy:
    """Base class of the sequential strategies.

    Parameters
    ----------
    problem : TuningProblem
    design : GPDesign
        Fusion design of :meth:`recommend`.
    seed : int or numpy.random.SeedSequence
        Root of every random draw (identification inputs, query thetas, sampled models).
    """

    name = "strategy"
    #: whether the strategy uses the model-based source at all
    uses_model = True

    def __init__(self, problem: TuningProblem, design: GPDesign = DEFAULT_DESIGN, seed=0):
        self.problem = problem
        self.design = design
        self.seed = seed
        #: identification samples before the first query, and queries at most (the subclasses' split)
        self.n_mb, self.n_queries = 0, problem.max_queries
        self._models: dict[tuple[int, ...], ModelEvidence] = {}
        self._fusion: dict[tuple, FusionGP] = {}
        #: local design points of the d > 1 model curve by identification ids, from :meth:`remember`
        self._local_points: dict[tuple[int, ...], tuple] = {}
        #: GP hyperparameters by a digest of the fit (:func:`mixtune.optim.kept_fits`), from :meth:`remember`
        self.kept_fits: dict[str, dict] = {}
        #: where the model-based curves of an identification computed by another process are found:
        #: ``ids -> arrays`` (:meth:`memo_curves`'s) or ``None``; set by a study on a store
        self.curve_source = None

    @property
    def mb_grid(self) -> np.ndarray:
        """Thetas of the model-based cost curve (the problem's grid)."""
        return self.problem.grid

    @property
    def n_planned_identification(self) -> int:
        """Identification samples the strategy plans before its first query (``n_mb``)."""
        return self.n_mb

    @property
    def n_planned_queries(self) -> int:
        """Queries the strategy plans at most (``n_queries``)."""
        return self.n_queries

    def _rng(self, *key: int) -> np.random.Generator:
        ss = self.seed if isinstance(self.seed, np.random.SeedSequence) else np.random.SeedSequence(self.seed)
        return np.random.default_rng(np.random.SeedSequence(ss.entropy, spawn_key=tuple(ss.spawn_key) + key))

    def propose(self, history: tuple[Record, ...], step: int, budget_left: int) -> Experiment | None:
        """The next experiment after ``history`` (``step``: experiments asked so far), or ``None``."""
        raise NotImplementedError  # pragma: no cover - abstract

    # ------------------------------------------------------------ shared pieces
    def _identification(self, step: int, n: int) -> Experiment:
        u = self.problem.identification_input.draw(int(n), self._rng(Stream.PROPOSE, step))
        return Experiment(Kind.IDENTIFY, int(n), u=u)

    def _query(self, theta) -> Experiment:
        p = self.problem
        theta = np.clip(np.asarray(theta, dtype=float).reshape(-1), p.box[:, 0], p.box[:, 1])
        return Experiment(Kind.QUERY, p.spec.L, theta=theta, reference=p.reference_signal())

    def _uniform_query(self, step: int) -> Experiment:
        box = self.problem.box
        return self._query(self._rng(Stream.PROPOSE, step).uniform(box[:, 0], box[:, 1]))

    #: whether :meth:`model_evidence` looks for an input nonlinearity the problem does not declare
    find_limits = False
    #: whether :meth:`model_evidence` replaces a model that misses its identification data by the
    #: flexible reference when that one reproduces them (:meth:`ModelEvidence._replace_misfitting`)
    reference_model = False
    #: whether the identification misfit's noise floor counts the noise's colour
    #: (:meth:`ModelEvidence.noise_floor`)
    coloured_noise = False

    def model_evidence(self, history) -> ModelEvidence | None:
        """The model-based evidence of the history's identification records (or of the
        problem's simulator); ``None`` before any identification. Built once per set of records.

        Its curve is evaluated on :attr:`mb_grid`; for ``d > 1`` it is then refined where the
        model puts the optimum (:meth:`ModelEvidence._local_design`).
        """
        ident = History(history).identification
        if self.problem.simulator is None and not ident:
            return None
        return self._evidence_of(ident, len(ident))

    def _evidence_of(self, records, *stream: int) -> ModelEvidence:
        """The model-based evidence identified from ``records`` (the simulator's, with one), built
        once per set of records; its sampled models and noise come from the streams keyed by
        ``stream`` (records identified for another purpose draw from others)."""
        p = self.problem
        key = tuple(r.id for r in records)
        if key not in self._models:
            known, curves = self._local_points.get(key), self._kept_curves(key)
            if p.simulator is not None:
                ev = ModelEvidence.from_simulator(p, self.mb_grid, self._rng(Stream.MODELS, 0), local_points=known,
                                                  curves=curves)
            else:
                ev = ModelEvidence.identify(p, records, self.mb_grid, self._rng(Stream.MODELS, *stream),
                                            self._rng(Stream.MODEL_NOISE, *stream), find_limits=self.find_limits,
                                            local_points=known, curves=curves, reference_model=self.reference_model,
                                            coloured_noise=self.coloured_noise)
            self._models[key] = ev
        return self._models[key]

    def memo(self) -> dict:
        """What the strategy derived that another process may reuse (JSON): for d > 1, the local design
        points of each identification's model curve, whose search costs GP fits, and the hyperparameters
        of the GP fits made inside :func:`mixtune.optim.kept_fits` (``kept_fits``). The same records and
        seed give the same points and fits, so a strategy that :meth:`remember` s them gives the same answers."""
        points = {**self._local_points, **{k: ev.local_points for k, ev in self._models.items() if ev.local_points}}
        return {"local_points": {",".join(map(str, k)): [np.asarray(p).tolist() for p in v]
                                 for k, v in points.items()},
                "fits": dict(self.kept_fits)}

    def memo_curves(self) -> dict[tuple[int, ...], dict[str, np.ndarray]]:
        """The model-based curves of each identification computed so far, as arrays by identification
        ids (:meth:`~mixtune.evidence.ModelEvidence.kept_curves`): they are most of the cost of a
        history's state, and the same records and seed give the same curves."""
        out = {}
        for key, ev in self._models.items():
            if ev.curve is not None:
                out[key] = {f"{name}.{k}": v for name, cost in ev.kept_curves().items() for k, v in cost.arrays().items()}
                out[key].update({f"model.{k}": v for k, v in ev.kept_model().items()})
        return out

    def _kept_curves(self, key: tuple[int, ...]) -> dict | None:
        """One identification's curves from :attr:`curve_source` (``None``: computed here)."""
        arrays = None if self.curve_source is None else self.curve_source(key)
        if not arrays:
            return None
        parts: dict[str, dict] = {}
        for name, v in arrays.items():
            part, _, field = str(name).partition(".")
            parts.setdefault(part, {})[field] = v
        model = parts.pop("model", {})
        try:
            return {"model": model, **{name: ModelBasedCost.from_arrays(d) for name, d in parts.items()}}
        except MixtuneError:
            return None  # damaged: computed again

    def remember(self, memo: dict) -> None:
        """Take what :meth:`memo` gave, from another process."""
        for k, v in (memo or {}).get("local_points", {}).items():
            key = tuple(int(i) for i in k.split(",") if i != "")
            self._local_points[key] = tuple(np.asarray(p, dtype=float) for p in v)
        fits = (memo or {}).get("fits", {})
        if isinstance(fits, dict):
            self.kept_fits.update(fits)

    def actuator(self, history):
        """The actuator the model of this history is simulated behind (declared, found, or ``None``)."""
        ev = self.model_evidence(history)
        return self.problem.actuator if ev is None or not ev.identified else ev.actuator

    def model_returns(self, history, theta) -> np.ndarray | None:
        """The sampled models' returns at other thetas (``M x n``; the same models as the
        model-based curve), or ``None`` without a model."""
        ev = self.model_evidence(history)
        return None if ev is None else ev.cost_at(theta).returns

    def model_free(self, history) -> list[ModelFreeEstimate]:
        """Model-free estimate (5.36) of every told query."""
        spec = self.problem.spec
        return [model_free_estimate(spec.stage_costs(r.y, r.u, r.reference), spec, r.theta)
                for r in History(history).queries]

    def evidence(self, history) -> Evidence:
        """The model-based curve (if the strategy uses the model) and the model-free points."""
        ev = self.model_evidence(history) if self.uses_model else None
        return Evidence(name=self.name, n_mb=History(history).n_identification_samples,
                        mb=None if ev is None else ev.curve, mf=self.model_free(history),
                        estimator=None if ev is None else ev.estimator)

    def fusion(self, history, design: GPDesign | None = None) -> Recommendation | None:
        """``theta*`` of the thesis's fusion GP (``design``, default the strategy's) on the history."""
        data = self.evidence(history)
        if data.mb is None and not data.mf:
            return None
        design = self.design if design is None else design
        ids = History(history).ids
        key = (design,) + ids
        if key not in self._fusion:
            # keep the fits of other designs on the same history; drop those of older histories
            self._fusion = {k: v for k, v in self._fusion.items() if k[1:] == ids}
            self._fusion[key] = choose_theta(data, self.problem, design)
        gp = self._fusion[key]
        spread = 0.0
        if data.mb is not None:
            ev = self.model_evidence(history)
            spread = ev.spread_at(np.asarray(gp.theta_star_, dtype=float).reshape(1, -1))
        return fusion_recommendation(gp, data, spread)

    def recommend(self, history, design: GPDesign | None = None) -> Recommendation | None:
        """``theta*`` from the told history (``None`` before any data)."""
        return self.fusion(history, design)
