"""The safe sequential strategy (``auto``): identify, then query one theta at a time inside
the safe set, and learn from the plant's answers how far to trust the model."""

from __future__ import annotations

import functools
from dataclasses import dataclass, field, replace
from enum import StrEnum

import numpy as np

from ..asktell import History, Kind, Recommendation
from ..checks import MAX_MISFIT, CheckBy, ModelChecks, larger_noise, noise_dof, run_checks
from ..errors import MixtuneError
from ..evidence import SAME_COST, worst_of
from ..plants import Saturation
from ..problem import TuningProblem
from .base import DEFAULT_DESIGN, Evidence, Strategy, Stream

__all__ = ["SafeSequential", "guard_weight", "SafeOptions", "SafeState", "Split", "Guard", "CheckNoise", "QueryVariance", "Trust", "Confirm",
           "Selection", "AUTO_SPLIT", "SUGGESTIVE_EVIDENCE", "default_n_mb"]

#: Identification share of the ``auto`` strategy: ``N_mb`` is ``AUTO_SPLIT * N_tot`` rounded
#: up to whole query lengths ``L``, the rest goes to queries (200 = 50 + 3 x 50 on the prototype).
AUTO_SPLIT = 0.25

#: With ``find_limits``, a search for an input nonlinearity on the first identification record that
#: gains more than this many nats of log marginal likelihood over the linear model (a Bayes
#: factor of about 4.5; a nonlinearity is kept at 3) asks for a second record before the first query.
SUGGESTIVE_EVIDENCE = 1.5

#: The least factor the noise correction takes the model's noise variance times: the outputs of a
#: query may lie closer to the models' mean than their spread alone explains, and the noise of a
#: plant is not nothing (:meth:`SafeSequential.noise_scale`).
MIN_NOISE_SCALE = 1e-4

#: surrogates that take the model's curve for data about the plant: not chosen once the plant
#: contradicts the model
_TRUSTING = ("data",)


class Split(StrEnum):
    """Where the budget left after the first query goes."""

    #: to more identification when the queries confirm the model, else to queries
    ADAPTIVE = "adaptive"
    #: to queries
    FIXED = "fixed"


class Guard(StrEnum):
    """Which discrepancy GP judges the safe set."""

    #: its amplitude counts how the discrepancy varies between the queries, not its level
    SHAPE = "shape"
    #: the acquisition's GP, whose amplitude counts the level too
    TOTAL = "total"


class CheckNoise(StrEnum):
    """The output noise variance of the simulation check."""

    #: the larger of the simulation residual and the innovation variance
    LARGER = "larger"
    #: the simulation residual alone (sharper, more false alarms on a short record)
    RESIDUAL = "residual"


class QueryVariance(StrEnum):
    """The variance of a query's return."""

    #: the spread of one noisy run's return under the identified model (under the flexible
    #: reference where the model misses its own data; with a simulator, its episodes' spread)
    RUN = "run"
    #: its own estimate (5.36), floored by that spread
    MODEL = "model"
    #: its own estimate (5.36) alone
    OWN = "own"


class Trust(StrEnum):
    """What a model the plant has contradicted keeps of its say over the safe set."""

    #: its whole veto: the safe set is the model's checks' alone
    CHECKS = "checks"
    #: its veto weighed by the evidence against it (:func:`~mixtune.checks.veto_weight`) against
    #: the plant GP's own safe set (:func:`~mixtune.acquisition.grow_from_plant`)
    WEIGHED = "weighed"
    #: as ``WEIGHED`` for the sampled models' veto; the guard (the model's shape, corrected by the
    #: queries) keeps its veto in proportion to how well it predicted each query before it was run,
    #: against the plant GP (:func:`guard_weight`)
    GUARDED = "guarded"


class Confirm(StrEnum):
    """What confirms the model, so that the adaptive split identifies the rest of the budget."""

    #: no query so far rejects it
    QUERIES = "queries"
    #: no query so far rejects it, one of them could have (the sampled models differ there),
    #: and the model identified since still passes against them
    TESTED = "tested"


class Selection(StrEnum):
    """How :func:`mixtune.surrogates.select` picks the surrogate."""

    PREQUENTIAL = "prequential"
    CHECK = "check"


def default_n_mb(n_total: int, L: int) -> int:
    """``AUTO_SPLIT * N_tot`` rounded up to whole queries; all of it when not even two queries fit."""
    n = int(n_total)
    if n < 2 * L:
        return n
    return n - max(1, int(np.floor((1 - AUTO_SPLIT) * n / L + 1e-9))) * L


@dataclass(frozen=True)
class SafeOptions:
    """How :class:`SafeSequential` decides; the defaults are ``auto``'s.

    Parameters
    ----------
    surrogates : tuple of str
        Candidates of the surrogate selection (:data:`mixtune.surrogates.SURROGATES`).
    acquisition : {'lcb', 'logei', 'model-density', 'kg'}
        Where to query inside the safe set (:func:`mixtune.acquisition.propose`).
    n_candidates : int
        Candidate thetas of the acquisition and of the safe set (a grid in d = 1, a Sobol
        design of the next power of two in d > 1).
    selection, split, guard, check, check_noise, query_variance, trust, confirm
        See :class:`Selection`, :class:`Split`, :class:`Guard`, :class:`~mixtune.checks.CheckBy`,
        :class:`CheckNoise`, :class:`QueryVariance`, :class:`Trust`, :class:`Confirm`.
    check_level : float
        The level at which the queries reject the model (:attr:`ModelChecks.rejected`).
    find_limits : bool
        Search for a static input nonlinearity (limits, a dead zone, a cubic) behind the model
        by the marginal likelihood (:func:`mixtune.sysid.find_input_nonlinearity`).
    reference_veto : bool
        For a model that misses its identification data, also refuse a candidate whose noise-free
        return under the flexible reference fitted to the same records
        (:meth:`~mixtune.evidence.ModelEvidence.reference`) is over the cost limit.
    reference_model : bool
        Replace a model that misses its identification data by that flexible reference when the
        reference reproduces them (:meth:`~mixtune.evidence.ModelEvidence._replace_misfitting`).
    gain_correction : bool
        Once the queries' gain check finds the plant's input gain off the model's (at
        ``check_level``), fit the surrogates to the sampled models at the gain it measured
        (:meth:`SafeSequential.gain_corrected`), and judge safety by each model's worse return at
        both gains.
    noise_correction : bool
        Once the queries' outputs vary less about the sampled models' than the models' noise says
        (the output check's lower tail at ``check_level``), run the models with the noise variance
        the queries show (:meth:`SafeSequential.noise_corrected`); where that lifts the models'
        veto of a theta, the queries do not confirm the model, and go on. Off by default: on the
        suite's held-out pairs it halves the regret behind a cubic actuator and raises it on some
        wrong delays (``docs/results.md``).
    pool_queries : bool
        Once the queries confirm the model, identify it again from their records as well as the
        identification records (:meth:`SafeSequential.pooled`).
    coloured_noise : bool
        Where the flexible reference's simulation residual on the identification records is
        coloured and independent of the input (:meth:`~mixtune.evidence.ModelEvidence.noise_coloured`),
        take the output noise as coloured as that residual: the checks judge the queries' outputs
        with its correlation (:meth:`~mixtune.evidence.ModelEvidence.noise_correlation`) and its
        variance net of the fit, and the identification misfit's noise floor counts the colour
        (:meth:`~mixtune.evidence.ModelEvidence.noise_floor`).
    """

    surrogates: tuple = ("data", "discrepancy", "cokriging")
    acquisition: str = "lcb"
    n_candidates: int = 101
    selection: Selection = Selection.PREQUENTIAL
    split: Split = Split.ADAPTIVE
    guard: Guard = Guard.SHAPE
    check: CheckBy = CheckBy.TRAJECTORY
    check_noise: CheckNoise = CheckNoise.LARGER
    query_variance: QueryVariance = QueryVariance.RUN
    trust: Trust = Trust.CHECKS
    confirm: Confirm = Confirm.QUERIES
    check_level: float = 0.05
    find_limits: bool = True
    reference_veto: bool = True
    reference_model: bool = True
    gain_correction: bool = True
    noise_correction: bool = False
    pool_queries: bool = False
    coloured_noise: bool = True

    def __post_init__(self):
        from ..acquisition import ACQUISITIONS
        from ..surrogates import SURROGATES

        for name, kind in (("selection", Selection), ("split", Split), ("guard", Guard), ("check", CheckBy),
                           ("check_noise", CheckNoise), ("query_variance", QueryVariance), ("trust", Trust),
                           ("confirm", Confirm)):
            value = getattr(self, name)
            try:
                object.__setattr__(self, name, kind(value))
            except ValueError:
                raise MixtuneError(f"{name}={value!r} must be one of {', '.join(repr(str(k)) for k in kind)}") from None
        if not 0 < self.check_level < 1:
            raise MixtuneError(f"check_level={self.check_level} must lie in (0, 1)")
        surrogates = tuple(self.surrogates)
        unknown = [c for c in surrogates if c not in SURROGATES]
        if unknown or not surrogates:
            raise MixtuneError(f"unknown surrogate(s) {unknown}; choose from {', '.join(SURROGATES)}")
        object.__setattr__(self, "surrogates", surrogates)
        if self.acquisition not in ACQUISITIONS:
            raise MixtuneError(f"unknown acquisition {self.acquisition!r}; choose from {', '.join(ACQUISITIONS)}")
        object.__setattr__(self, "find_limits", bool(self.find_limits))
        object.__setattr__(self, "reference_veto", bool(self.reference_veto))
        object.__setattr__(self, "reference_model", bool(self.reference_model))
        object.__setattr__(self, "gain_correction", bool(self.gain_correction))
        object.__setattr__(self, "noise_correction", bool(self.noise_correction))
        object.__setattr__(self, "pool_queries", bool(self.pool_queries))
        object.__setattr__(self, "coloured_noise", bool(self.coloured_noise))
        object.__setattr__(self, "n_candidates", int(self.n_candidates))


@dataclass
class SafeState:
    """What :class:`SafeSequential` derived from one history: the evidence, the surrogate
    selected and its scores, the safe set, the acquisition's guard and the source data."""

    evidence: Evidence
    surrogate: object
    scores: dict
    safe: object
    guard: object
    source: object
    #: ``(theta, log J, variance)`` of the safe seed when its cost is known without a query
    #: (:meth:`~mixtune.evidence.ModelEvidence.known_cost`): the guard and the plant GP take it
    #: as data, and no query is spent there while another theta is safe
    known: tuple | None = None
    #: the model evidence the state was built on (:meth:`SafeSequential.gain_corrected`, or
    #: :meth:`SafeSequential.pooled`)
    model: object = None
    #: whether that model was identified from the queries' records too (:meth:`SafeSequential.pooled`)
    pooled: bool = False


@dataclass
class _Memo:
    """What a :class:`SafeSequential` keeps between calls, by history."""

    #: surrogate fits by (name, identification ids, query ids of the prefix)
    fits: dict = field(default_factory=dict)
    #: the state and theta* of the latest history
    states: dict = field(default_factory=dict)
    #: the states of the latest history and its prefixes on the model of their identification
    #: records alone, which the queries check (the state itself, unless :meth:`SafeSequential.pooled`)
    bases: dict = field(default_factory=dict)
    theta_stars: dict = field(default_factory=dict)
    checks: dict = field(default_factory=dict)
    rejected: dict = field(default_factory=dict)


def guard_weight(box, src, log_limit: float, fits=None, name: str = "guard", n_seed: int = 0) -> float:
    """How much of its veto over the safe set the guard keeps once the plant has contradicted the
    model: the Bayes factor of the guard (surrogate ``name`` on ``src``) against the plant GP
    (:func:`~mixtune.strategies.safeopt.plant_gp`, prior mean ``log_limit``) on the queries, each
    predicted from the points before it, capped at 1. ``n_seed``: points in front of the queries
    whose cost is known without a query (:meth:`SourceData.with_point`); they are predicted by
    neither side. ``fits``: the guard's fits by the number of queries before the predicted one.

    The guard is the model's shape fitted to the queries; the plant GP knows nothing of the model.
    Where the model's shape is right the guard predicts each new query at least as well and keeps
    its whole veto; where it is wrong the plant GP's predictions win and the veto falls with the
    evidence against the guard. No constant is chosen: the cap at 1 leaves the guard its veto
    until the plant's answers speak against it.
    """
    from scipy.stats import norm

    from ..surrogates import fit_surrogate
    from .safeopt import plant_gp

    fits = {} if fits is None else fits
    log_bf = 0.0
    for j in range(max(1, n_seed), src.n_queries):  # the plant GP needs one point to predict from
        i = j - n_seed
        if i not in fits:
            fits[i] = fit_surrogate(name, src.first(j))
        x = src.q_theta[j : j + 1]
        m, v = fits[i].predict_log(x)
        pm, pv = plant_gp(box, src.q_theta[:j], src.q_log[:j], src.q_var[:j], log_limit).predict_log(x)
        y, s2 = float(src.q_log[j]), float(src.q_var[j])
        log_bf += float(norm.logpdf(y, m[0], np.sqrt(v[0] + s2)) - norm.logpdf(y, pm[0], np.sqrt(pv[0] + s2)))
    return float(np.exp(min(log_bf, 0.0)))


class _NamedFits:
    """One surrogate's fits of a :class:`_PrefixFits` by the number of queries alone."""

    def __init__(self, fits, name: str):
        self.fits, self.name = fits, name

    def __contains__(self, n):
        return (self.name, n) in self.fits

    def __getitem__(self, n):
        return self.fits[(self.name, n)]

    def __setitem__(self, n, v):
        self.fits[(self.name, n)] = v


class _PrefixFits:
    """The ``(name, n)`` -> fit mapping of :func:`mixtune.surrogates.select` over a memo's fits,
    keyed by the identification and the first ``n`` query ids."""

    def __init__(self, fits: dict, ident: tuple, qids: tuple):
        self.fits, self.ident, self.qids = fits, ident, qids

    def _key(self, k):
        name, n = k
        return (name, self.ident, self.qids[:n])

    def __contains__(self, k):
        return self._key(k) in self.fits

    def __getitem__(self, k):
        return self.fits[self._key(k)]

    def __setitem__(self, k, v):
        self.fits[self._key(k)] = v


class SafeSequential(Strategy):
    """Identify, then query one theta at a time where the acquisition says, inside the safe set.

    After the identification experiment (``n_mb`` samples; 0 for none, and none with a
    simulator) the model-based cost is computed on the options' candidates (for ``d > 1`` a
    Sobol design refined around the model's optimum). With the adaptive split the budget left
    after the first query goes to one more identification record when the queries do not
    reject the model (:attr:`ModelChecks.rejected`), otherwise to queries. Before each query
    every candidate surrogate is scored by the prequential density of the queries so far and
    the best is refitted (:func:`mixtune.surrogates.select`). The safe set is judged by the
    ``discrepancy`` surrogate (which keeps the model's error bars), a guard GP and the sampled
    models, each at its worst over a gain error the size of the model's misfit
    (:meth:`~mixtune.evidence.ModelEvidence.safety_cost_at`). The first query goes where those
    worst returns are smallest on average inside the safe set (:meth:`_first_query`), each later
    one maximises the acquisition over it (:mod:`mixtune.acquisition`). A safe seed whose cost the
    model knows without a query (the open loop: :meth:`~mixtune.evidence.ModelEvidence.known_cost`)
    is data to the guard, the acquisition and the plant GP, and no query goes there while another
    theta is safe. ``theta*`` is the minimiser of the selected surrogate's predicted plant cost over
    the safe set, past the queries (once the plant has contradicted the model) penalised by the sd
    that extrapolating adds (:func:`mixtune.acquisition.theta_star`).
    Once the plant contradicts the model it stays contradicted, and ``theta*`` is never taken
    from a surrogate that treats the model's curve as plant data.

    A model that misses its own identification data can put its optimum where the loop is ruined.
    With ``reference_model`` a flexible reference fitted to the same records replaces it when
    that one reproduces them (:meth:`~mixtune.evidence.ModelEvidence._replace_misfitting`); where
    it does not (a nonlinearity), with ``reference_veto`` no theta is safe where the flexible reference fitted to the same
    records sees the loop's return over the cost limit (:meth:`_reference_veto`).

    With ``find_limits`` and no declared actuator, a static input nonlinearity (limits, a dead
    zone, a cubic) is searched for by the marginal likelihood and, when found, used as if
    declared; when the first record's evidence is suggestive but not
    conclusive (:data:`SUGGESTIVE_EVIDENCE`), a second record is identified first.

    Parameters
    ----------
    problem : TuningProblem
    n_mb : int, optional
        Identification samples before the first query (default :func:`default_n_mb`).
    options : SafeOptions
    safety : mixtune.acquisition.Safety, optional
        The safe theta, the cost limit and the two safety checks' levels.
    seed : int or numpy.random.SeedSequence
    name : str
    """

    def __init__(self, problem: TuningProblem, n_mb: int | None = None, options: SafeOptions | None = None,
                 safety=None, seed=0, name: str = "auto"):
        from ..acquisition import Safety

        super().__init__(problem, DEFAULT_DESIGN, seed)
        self.options = SafeOptions() if options is None else options
        L, n = problem.spec.L, problem.n_total
        if problem.simulator is not None:
            if n_mb:
                raise MixtuneError("with a simulator as the model nothing is identified; leave N_mb at 0")
            n_mb = 0
        n_mb = default_n_mb(n, L) if n_mb is None else int(n_mb)
        if not 0 <= n_mb <= n:
            raise MixtuneError(f"N_mb = {n_mb} must lie between 0 and the budget {n}")
        if problem.box.shape[0] != 1 and "posterior" in self.options.surrogates:
            raise MixtuneError("the 'posterior' surrogate needs a scalar theta; drop it from the surrogates for d > 1")
        self.n_mb = n_mb
        self.n_queries = (n - n_mb) // L
        self.safety = Safety() if safety is None else safety
        self.safety.theta0(problem.box)  # validate now, not at the first query
        self.find_limits = self.options.find_limits
        self.reference_model = self.options.reference_model
        self.coloured_noise = self.options.coloured_noise
        self._name = name
        self._memo = _Memo()

    @property
    def name(self) -> str:
        return self._name

    def memo(self) -> dict:
        """:meth:`Strategy.memo`, with the veto weight the checks of each earlier history left the
        model (:meth:`_rejected_at`): each needs that history's whole state, surrogates and all."""
        out = super().memo()
        out["rejected"] = {",".join(map(str, ids)): w for ids, w in self._memo.rejected.items()}
        return out

    def remember(self, memo: dict) -> None:
        super().remember(memo)
        rejected = (memo or {}).get("rejected", {})
        for k, w in rejected.items() if isinstance(rejected, dict) else ():
            if w is None or (isinstance(w, (int, float)) and not isinstance(w, bool) and np.isfinite(w)):
                ids = tuple(int(i) for i in str(k).split(",") if i != "")
                self._memo.rejected.setdefault(ids, None if w is None else float(w))

    @property
    def mb_grid(self) -> np.ndarray:
        box, n = self.problem.box, self.options.n_candidates
        if box.shape[0] == 1:
            return np.linspace(box[0, 0], box[0, 1], n)[:, None]
        from scipy.stats import qmc

        m = int(np.ceil(np.log2(max(n, 2))))  # a Sobol design of 2^m points
        return box[:, 0] + qmc.Sobol(box.shape[0], seed=0).random_base2(m) * (box[:, 1] - box[:, 0])

    # ------------------------------------------------------------------ the state of a history
    def state(self, history) -> SafeState | None:
        """Surrogate, scores, safe set and guard for the told history (``None`` before any data): on
        the model the queries check, or, once they confirm it, on the one identified from their
        records too (:meth:`pooled`)."""
        h = History(history)
        if h.ids in self._memo.states:
            return self._memo.states[h.ids]
        base = self._build_state(history, self.gain_corrected(history), h.identification_ids)
        # kept for the history's prefixes and extensions: deciding on this one builds its prefixes'
        self._memo.bases = {k: v for k, v in self._memo.bases.items()
                            if k == h.ids[:len(k)] or h.ids == k[:len(h.ids)]} | {h.ids: base}
        state = base
        pooled = None if base is None else self.pooled(history)
        if pooled is not None:
            state = self._build_state(history, pooled, ("pooled",) + h.ids, checked=base.source)
        self._memo.states = {h.ids: state}
        self._memo.theta_stars = {}
        return state

    def _base_state(self, history) -> SafeState | None:
        """The state of the history on the model of its identification records alone (the one the
        queries check)."""
        ids = History(history).ids
        if ids not in self._memo.bases:
            self.state(history)
        return self._memo.bases.get(ids)

    def _build_state(self, history, ev, fits_key: tuple, checked=None) -> SafeState | None:
        """The state of ``history`` on the model evidence ``ev``; ``fits_key`` keys its surrogate
        fits, ``checked`` is the source data of the model the queries checked (default: this
        state's own)."""
        from ..acquisition import cost_limit, safe_set
        from ..surrogates import SourceData, fit_surrogate, select

        h = History(history)
        data = self.evidence(history)
        mb, mf = data.mb, data.mf
        if mb is None and not mf:
            return None
        pooled = checked is not None
        if ev is not None and ev is not self.model_evidence(history):
            mb = ev.curve
            if pooled:
                data = replace(data, mb=mb, estimator=ev.estimator)
        misfit = 0.0 if ev is None else ev.misfit
        q_theta = np.array([e.theta for e in mf]).reshape(len(mf), self.problem.dim)
        src = SourceData.from_costs(
            self.problem.box,
            None if mb is None else mb.theta, None if mb is None else np.maximum(mb.mean, 1e-300),
            None if mb is None else mb.var,
            q_theta, [e.mean for e in mf], self._query_variances(ev, mf, q_theta, misfit),
            misfit=misfit,
            mb_returns=None if mb is None else np.maximum(mb.returns, 1e-300),
            memo=None if ev is None else ev.memo,
        )
        fits = _PrefixFits(self._memo.fits, fits_key, h.query_ids)
        checked = src if checked is None else checked
        opts = self.options
        candidates = opts.surrogates
        if opts.check == CheckBy.TRAJECTORY and src.n_queries and self._model_rejected(history, checked):
            # the plant contradicts the model: no surrogate that takes its curve for plant data
            candidates = tuple(c for c in candidates if c not in _TRUSTING) or candidates
        surrogate, scores = select(src, candidates, fits, prefer=candidates[0], rule=str(opts.selection))
        # where to query is decided by the surrogate that trusts the model no more than its prior
        # allows (the discrepancy surrogate), whether it is safe by the guard
        guard = safe_guard = surrogate
        cand = self.mb_grid if mb is None else mb.theta  # with the locally refined points for d > 1
        known = None if mb is None else self._known_seed(ev, cand)
        # the safety side (guard, plant GP) and the acquisition take a seed whose cost is known as data
        guard_src = src if known is None else src.with_point(*known)
        if mb is not None:
            names = ("discrepancy", "guard") if opts.guard == Guard.SHAPE else ("discrepancy",)
            keys = [(name if known is None else name + "+seed", src.n_queries) for name in names]
            for name, key in zip(names, keys):
                if key not in fits:
                    fits[key] = fit_surrogate(name, guard_src)
            guard, safe_guard = fits[keys[0]], fits[keys[-1]]
        limit = cost_limit(self.safety, self.problem.box, None if mb is None else mb.theta,
                           None if mb is None else mb.mean, None if ev is None else ev.cost_at)
        safe = safe_set(cand, safe_guard, self.safety, limit, None if mb is None else self._safety_curve(history, ev))
        if opts.reference_veto and ev is not None and ev.identified and misfit > MAX_MISFIT:
            safe = self._reference_veto(safe, ev, limit)
        weight = self.veto_weight(history, checked) if mb is not None and src.n_queries else None
        if weight is not None and weight < 1 and opts.trust in (Trust.WEIGHED, Trust.GUARDED):
            gw = guard_weight(self.problem.box, guard_src, float(np.log(limit)), _NamedFits(fits, keys[-1][0]),
                              names[-1], n_seed=0 if known is None else 1) if opts.trust == Trust.GUARDED else None
            safe = self._grow_from_plant(safe, guard_src, weight, guard_weight=gw)
        return SafeState(data, surrogate, scores, safe, guard, src, known, model=ev, pooled=pooled)

    def _grow_from_plant(self, safe, src, weight: float, guard_weight: float | None = None):
        """The safe set once the plant has contradicted the model: the model's checks and the
        plant GP's (:func:`~mixtune.strategies.safeopt.plant_gp`, prior mean at the cost limit),
        weighed by ``weight`` (:func:`mixtune.acquisition.grow_from_plant`; ``guard_weight``: the
        guard's veto weighed on its own)."""
        from ..acquisition import grow_from_plant
        from .safeopt import plant_gp, safeopt_sets

        gp = plant_gp(self.problem.box, src.q_theta, src.q_log, src.q_var, float(np.log(safe.limit)))
        # no seed is declared safe to the plant GP: the model's set holds it, and SafeOpt's
        # choice would spend a query on a seed it knows nothing of
        sets = safeopt_sets(gp, safe.theta, safe.limit, self.safety.beta)
        return grow_from_plant(safe, sets, weight, self.safety.alpha, self.safety.beta, guard_weight=guard_weight)

    def _reference_veto(self, safe, ev, limit: float):
        """``safe`` less the candidates whose noise-free return under the flexible reference of the
        identification records (delay 1, behind the actuator in use) is over ``limit``: a model that
        misses its data may put its optimum where a model that fits the data sees the loop ruined.
        Noise only adds to a return, so this vetoes nothing the reference sees as safe. The seed stays."""
        r = ev.reference_return(safe.theta)
        mask = np.asarray(safe.mask, dtype=bool) & (np.nan_to_num(r, nan=np.inf) <= limit)
        if safe.seed is not None:
            mask[safe.seed] = True
        return replace(safe, mask=mask)

    def _known_seed(self, ev, cand) -> tuple | None:
        """``(theta, log J, variance)`` of the safe seed (the candidate nearest the declared safe
        theta, as :func:`~mixtune.acquisition.safe_set` takes it) when the identified model knows
        its cost without a query (:meth:`~mixtune.evidence.ModelEvidence.known_cost`), else ``None``."""
        if ev is None or not ev.identified:
            return None
        from ..acquisition import seed_index

        seed = np.asarray(cand[seed_index(cand, self.safety, self.problem.box)], dtype=float)[None, :]
        found = ev.known_cost(seed)
        return None if found is None else (seed, *found)

    @staticmethod
    def _query_mask(state: SafeState) -> np.ndarray:
        """The safe set's mask less a seed whose cost is known, while another candidate is safe."""
        mask = np.asarray(state.safe.mask, dtype=bool).copy()
        if state.known is not None and state.safe.seed is not None and mask.sum() > 1:
            mask[state.safe.seed] = False
        return mask

    def _query_variances(self, ev, mf, q_theta, misfit: float) -> np.ndarray:
        """The variance of each query's return.

        A query's own estimate (5.36) reads the scatter of its window sums, which holds the
        step response's transient as well as the noise: a run still settling scatters far more
        from one window to the next than from one run to the next. When the identified model
        reproduces its own data (misfit <= :data:`MAX_MISFIT`: a biased model's residual is model
        error, not noise), the spread of one noisy run's return under it
        (:meth:`~mixtune.evidence.ModelEvidence.run_variance`, the residual's colour included)
        is that run-to-run scatter: ``QueryVariance.RUN`` takes it, ``MODEL`` floors (5.36) by
        it. For a model that misses its data (misfit > :data:`MAX_MISFIT`) the runs are the flexible
        reference's fitted to the same records (:meth:`~mixtune.evidence.ModelEvidence.reference`):
        (5.36) takes the ``L - T + 1`` overlapping windows of a run that has settled for
        independent ones, and falls far below the scatter from one run to the next. With a
        simulator the runs are the simulator's episodes at that theta: the model's scatter from
        one run to the next, its parameter uncertainty included. A wrong simulator's scatter is
        not the plant's, but a run from a push (the cart-pole's) holds the transient in its
        first windows, which (5.36) reads as noise, and it overstates the plant's scatter far
        more than the simulator's misses it (the cart-pole with a short design pole)."""
        var = np.array([e.var_mean for e in mf], dtype=float)
        if ev is None or not mf or self.options.query_variance == QueryVariance.OWN:
            return var
        if ev.identified:
            # each query's runs drawn from its own stream: its variance does not depend on the queries
            # after it, so a history's prefix sees the same data as its own state did
            run = np.concatenate([ev.run_variance(q_theta[i : i + 1], self._rng(Stream.QUERY_VARIANCE, i),
                                                  reference=misfit > MAX_MISFIT)
                                  for i in range(q_theta.shape[0])])
        else:
            run = ev.cost_at(q_theta).returns.var(axis=0, ddof=1)
        return run if self.options.query_variance == QueryVariance.RUN else np.maximum(var, run)

    # ------------------------------------------------------------------ model checks
    def model_checks(self, history, src=None) -> ModelChecks | None:
        """What the plant's data say of the model (:class:`~mixtune.checks.ModelChecks`); ``None``
        without an identified model or before a query. ``src``: the history's source data, when
        the caller is building its state."""
        from ..surrogates import model_check

        h = History(history)
        key = (h.identification_ids, h.query_ids)
        if key not in self._memo.checks:
            out = None
            ev = self.model_evidence(history) if h.identification and h.queries else None
            if ev is not None and ev.identified:
                src = self._base_state(history).source if src is None else src
                # the sampled models share one noise estimate of ``dof`` degrees of freedom: the
                # cost and output checks count its error as well as the models' spread
                noise, dof = self._check_noise(ev), noise_dof(ev.estimator)
                records = [(ev.received(r.u), r.y) for r in h.queries]
                cost_p = model_check(src, ev.noise_level_cov(src.q_theta, dof))[2]
                out = run_checks(ev.samples, records, noise, src.misfit, cost_p, self.options.check_level,
                                 self.options.check, self._check_correlation(ev), dof)
            self._memo.checks[key] = out
        return self._memo.checks[key]

    def _check_noise(self, ev) -> float:
        """The output noise variance the checks judge the queries with (``check_noise``): the in-sample
        simulation residual underestimates the noise of a small record.

        Where the noise is coloured (:meth:`~mixtune.evidence.ModelEvidence.noise_coloured`), the innovation variance is not the output
        noise's variance, and the simulation residual, which is, is taken net of the fit: its
        mean square over ``n`` samples times ``n / (n - p)`` for the model's ``p`` parameters (the
        least-squares correction; a fit to a few slow noise cycles absorbs part of them)."""
        est = ev.estimator
        noise = larger_noise(est) if self.options.check_noise == CheckNoise.LARGER else est.output_noise_variance_
        if ev.noise_coloured():
            n, p = est.n_samples_, est.orders_.n_params
            noise = max(noise, est.output_noise_variance_ * n / max(n - p, 1))
        return noise

    def _check_correlation(self, ev):
        """The output noise's correlation the checks judge the queries with: ``None`` (white) but
        where the noise is coloured (:meth:`~mixtune.evidence.ModelEvidence.noise_coloured`, with
        ``coloured_noise``), that of the flexible reference's residual (``nk = 0``, so that a
        wrong delay cannot colour it)."""
        if not ev.noise_coloured():
            return None
        return functools.partial(ev.noise_correlation, estimator=ev.reference(0))

    def _model_rejected(self, history, src=None) -> bool:
        """Whether the plant has contradicted the model at any query so far: once rejected, a
        model stays rejected (a later check that passes does not undo what an earlier one saw)."""
        return self.veto_weight(history, src) is not None

    def veto_weight(self, history, src=None) -> float | None:
        """How much of its veto over the safe set the model keeps (``None``: the plant has not
        contradicted it): the smallest :attr:`ModelChecks.veto_weight` of the checks that
        rejected it after any query so far (and, with ``Confirm.TESTED``, on the whole history)."""
        ends = [i + 1 for i, r in enumerate(history) if r.kind == Kind.QUERY]
        if self.options.confirm == Confirm.TESTED and ends and ends[-1] < len(history):
            ends.append(len(history))  # the model identified since, against the same queries
        weights = [self._rejected_at(history[:e], src if e == len(history) else None) for e in ends]
        weights = [w for w in weights if w is not None]
        return min(weights) if weights else None

    def _rejected_at(self, history, src=None) -> float | None:
        """The veto weight the checks of this history alone leave the model, ``None`` when they
        do not reject it (memo per history)."""
        ids = History(history).ids
        if ids not in self._memo.rejected:
            checks = self.model_checks(history, src) if History(history).identification else None
            self._memo.rejected[ids] = checks.veto_weight if checks is not None and checks.rejected else None
        return self._memo.rejected[ids]

    def _wants_another_record(self, history) -> bool:
        """With ``find_limits``, whether the first identification record's search for an input
        nonlinearity gained more than :data:`SUGGESTIVE_EVIDENCE` nats over the linear model."""
        h = History(history)
        if not self.find_limits or len(h.identification) != 1 or self.problem.actuator is not None:
            return False
        found = self.model_evidence(history).search  # None where none ran: the reference took the model's place
        return found is not None and found.log_evidence_gain > SUGGESTIVE_EVIDENCE

    # ------------------------------------------------------------------ ask
    def propose(self, history, step, budget_left):
        from ..acquisition import propose, refine_safely

        h = History(history)
        L = self.problem.spec.L
        n_ident, n_done = len(h.identification), len(h.queries)
        if self.n_mb > 0 and n_ident == 0:
            return self._identification(step, self.n_mb)
        if n_done == 0 and budget_left - self.n_mb >= L and self._wants_another_record(history):
            return self._identification(step, self.n_mb)  # the actuator's limits need more data
        first_query = next((i for i, r in enumerate(history) if r.kind == Kind.QUERY), len(history))
        n_first = len(History(history[:first_query]).identification)  # identified before querying
        if n_ident > n_first:  # the adaptive split spent the rest on identification
            return None
        if self.options.split == Split.ADAPTIVE and n_ident >= 1 and n_done >= 1 and budget_left > 0:
            if self._confirmed(history):
                # the queries confirm the model: more data sharpens it more than another query would
                return self._identification(step, budget_left)
        if n_done >= self.n_queries or budget_left < L:
            return None
        state = self.state(history)
        if state is None:  # model-free, nothing told yet: start at the declared safe theta
            return self._query(self.safety.theta0(self.problem.box))
        first = self._first_query(history, state) if n_done == 0 else None
        if first is not None:
            return self._query(first)
        mb_mean = None if state.evidence.mb is None else state.evidence.mb.mean
        # where to learn is decided with the model's error bars (the discrepancy surrogate): a
        # surrogate that trusts the model has none, and would ask for the same theta again
        guard, safe, kind = state.guard, state.safe, self.options.acquisition
        theta = propose(guard, safe.theta, self._query_mask(state), kind=kind, rng=self._rng(Stream.PROPOSE, step),
                        mb_mean=mb_mean)
        if self.problem.dim > 1 and kind in ("lcb", "logei"):
            best = float(guard.predict_log(guard.data.q_theta)[0].min())
            refined = refine_safely(guard, safe.guard, safe, self.safety, self._returns_at(history), kind=kind,
                                    best_log=best)
            theta = theta if refined is None else refined
        return self._query(theta)

    def _first_query(self, history, state: SafeState) -> np.ndarray | None:
        """Where the model puts the optimum inside the safe set: the safe candidate of the smallest
        mean return over the sampled models, each at its worst over the gain error its misfit
        allows (:meth:`~mixtune.evidence.ModelEvidence.safety_cost_at`); without a model, ``theta*``.
        ``None`` (the acquisition decides) when that is a seed whose cost is known and another
        candidate is safe.

        The mean of the returns, not a GP through them: near the stability margin a few sampled
        models' returns explode, the Monte Carlo mean's variance with them, and a GP that weighs
        each point by that variance smooths the rise away and puts the optimum on the margin."""
        ev = self.model_evidence(history)
        if ev is None or state.evidence.mb is None:
            return self._theta_star(history, state)
        cost = ev.safety_curve
        with np.errstate(over="ignore", invalid="ignore"):
            mean = np.asarray(cost.returns, dtype=float).mean(axis=0)
        mean = np.where(state.safe.mask & np.isfinite(mean), mean, np.inf)
        if not np.isfinite(mean).any():
            return self._theta_star(history, state)
        best = int(np.argmin(mean))
        if state.known is not None and best == state.safe.seed:
            # the model puts the optimum at the seed, whose cost is known: learn where the acquisition says
            return None if state.safe.mask.sum() > 1 else np.asarray(cost.theta[best], dtype=float)
        return np.asarray(cost.theta[best], dtype=float)

    def _noise_confirmed(self, history) -> bool:
        """Whether the queries confirm the model's noise as far as its safety goes: no noise
        correction (:meth:`noise_corrected`), or one that leaves every theta the sampled models
        put over the cost limit (more than ``alpha`` of them) there. A correction that lifts the
        models' veto somewhere has found the model wrong where it matters; one of a few tens of
        per cent, which an identification of a few dozen samples leaves in its noise estimate,
        does not keep the queries going."""
        ev, plain = self.noise_corrected(history), self.model_evidence(history)
        if ev is None or ev is plain:
            return True
        limit = self._base_state(history).safe.limit

        def vetoed(cost):
            with np.errstate(invalid="ignore"):
                return np.mean(np.nan_to_num(np.asarray(cost.returns, dtype=float), nan=np.inf) > limit,
                               axis=0) > self.safety.alpha

        return not np.any(vetoed(plain.safety_curve) & ~vetoed(ev.safety_curve))

    def _confirmed(self, history) -> bool:
        """Whether the queries so far confirm the model of the identification records: none of
        them has contradicted it (:meth:`veto_weight`), their noise does not lift its veto
        (:meth:`_noise_confirmed`), and with ``Confirm.TESTED`` one of them could have
        contradicted it (:meth:`_tested`)."""
        h = History(history)
        if not h.identification or not h.queries:
            return False
        return (not self._model_rejected(history, self._base_state(history).source) and self._noise_confirmed(history)
                and (self.options.confirm == Confirm.QUERIES or self._tested(history)))

    def pooled(self, history):
        """With ``pool_queries``, once the queries confirm the model (:meth:`_confirmed`) and it
        needed neither a gain nor a noise correction, nor takes the noise for coloured: the model
        evidence identified from the identification records and the queries' records together,
        else ``None``.

        A query is a closed-loop run of the same plant from rest, its input the policy's
        commands: data for the direct prediction-error method, which stays consistent in closed
        loop where the model's structure and noise model are right, and that is what the queries
        have just failed to refute (not where the noise was found coloured: ARX's noise model is
        white). Without it the model that picks ``theta*`` is identified from
        the identification records alone, and every sample of the queries sharpens only the
        cost's fusion, not the model: with one query of ``L`` samples in ``N_tot``, the model has
        ``N_tot - L`` samples where the model-based strategy's has ``N_tot``. The checks still
        judge the model the queries did not see."""
        h = History(history)
        if not self.options.pool_queries or not self._confirmed(history):
            return None
        ev = self.gain_corrected(history)
        if ev is None or not ev.identified or ev is not self.model_evidence(history) or ev.noise_coloured():
            return None
        records = tuple(r for r in history if r.kind in (Kind.IDENTIFY, Kind.QUERY))
        return self._evidence_of(records, len(h.identification), len(h.queries))

    def _tested(self, history) -> bool:
        """Whether a query so far could have contradicted the model: one where the sampled models
        do not all predict the same cost (at the open loop no input reaches the plant, and every
        model agrees)."""
        ev = self.model_evidence(history)
        if ev is None:
            return False
        thetas = np.array([r.theta for r in History(history).queries]).reshape(-1, self.problem.dim)
        if not thetas.size:
            return False
        r = np.log(np.maximum(np.asarray(ev.cost_at(thetas).returns, dtype=float), 1e-300))
        return r.shape[0] > 1 and bool((r.var(axis=0, ddof=1) > SAME_COST).any())

    def gain_corrected(self, history):
        """The history's model evidence; with ``gain_correction``, once a query's gain check
        (:func:`~mixtune.sysid.validation.gain_of`: the plant's output against the sampled models'
        on the queries' own inputs) finds the gain off at ``check_level``, the evidence with the
        sampled models' input gain times the one measured
        (:meth:`~mixtune.evidence.ModelEvidence.with_gain`). Not where the budget went to
        identification after the last query: the queries confirmed the model, and the sharper model
        of all the records may find a gain error of a few per cent that the checks had no reason to
        see; correcting a confirmed model by it would only move theta*. On top of the noise
        correction (:meth:`noise_corrected`)."""
        ev = self.noise_corrected(history)
        h = History(history)
        if not self.options.gain_correction or ev is None or not ev.identified or not h.queries:
            return ev
        if history[-1].kind != Kind.QUERY:
            return ev  # identified since the last query: the queries confirmed the model
        key = ("gain",) + h.ids
        if key not in self._memo.checks:
            g, p = self._gain_check(history)
            self._memo.checks[key] = ev.with_gain(1.0 + g) if p < self.options.check_level and g > -1.0 else ev
        return self._memo.checks[key]

    def _gain_check(self, history) -> tuple[float, float]:
        """``(g, p)`` of the gain check of the history's queries against its (noise-corrected)
        model evidence."""
        from ..sysid.validation import gain_of, predictive

        ev = self.noise_corrected(history)
        records = [(ev.received(r.u), r.y) for r in History(history).queries]
        noise = self._check_noise(ev) * ev.noise_scale
        g, _, p = gain_of(list(predictive(ev.samples, records, noise, self._check_correlation(ev))))
        return g, p

    def noise_corrected(self, history):
        """The history's model evidence; with ``noise_correction``, once the queries' outputs vary
        less about the sampled models' than the models' noise says (:meth:`noise_scale`), the
        evidence with the output noise variance the queries measured
        (:meth:`~mixtune.evidence.ModelEvidence.with_noise`).

        A linear model of a plant behind a nonlinear actuator takes the error the nonlinearity
        makes on its identification input for noise, and a loop that moves the actuator less
        does not see that error: the model's noise term then makes up most of its cost, its
        safety checks veto every theta, and a query at the open loop, where only noise makes the
        cost, shows the plant's to be a fraction of it."""
        ev = self.model_evidence(history)
        if not self.options.noise_correction or ev is None or not ev.identified or not History(history).queries:
            return ev
        key = ("noise",) + History(history).ids
        if key not in self._memo.checks:
            scale = self.noise_scale(history)
            self._memo.checks[key] = ev if scale is None else ev.with_noise(scale)
        return self._memo.checks[key]

    def noise_scale(self, history) -> float | None:
        """The factor the queries find the model's output noise variance off by, or ``None``.

        The output check's statistic ``d2 = sum r' S^-1 r`` (:func:`~mixtune.sysid.simulation_check`:
        the queries' outputs against the sampled models' on the same inputs, ``S`` the models'
        spread ``C`` plus the noise) is ``chi2(n)`` when the plant is one of the models. Here the
        noise is the smaller of the model's estimates, its in-sample simulation residual (the
        output check judges by the larger, :meth:`_check_noise`: each tail is tested against the
        estimate that makes it the harder to reach). That estimate has ``n_id - p`` degrees of
        freedom of its own (``n_id`` identification samples, ``p`` parameters), so ``d2 / n`` is an
        ``F(n, n_id - p)`` ratio of two noise estimates when the plant is one of the models; where it
        falls in that distribution's lower tail at ``check_level``, the outputs are quieter than
        the identification's noise can explain: the factor is the ``s`` at
        which ``sum r' (C + s S_noise)^-1 r = n`` (the moment estimate of the noise the queries
        show; at least :data:`MIN_NOISE_SCALE`), relative to that estimate."""
        from scipy import optimize, stats

        from ..sysid.validation import chi_square_of, predictive

        ev = self.model_evidence(history)
        h = History(history)
        if ev is None or not ev.identified or not h.queries:
            return None
        noise, corr = float(ev.estimator.output_noise_variance_), self._check_correlation(ev)
        records = [(ev.received(r.u), r.y) for r in h.queries]
        parts = list(predictive(ev.samples, records, noise, corr))
        d2, n, _ = chi_square_of(parts)
        dof = max(int(ev.estimator.n_samples_) - int(ev.estimator.orders_.n_params), 1)
        if n == 0 or stats.f.cdf(d2 / n, n, dof) >= self.options.check_level:
            return None
        # each record's models' spread C and noise covariance N (S = C + N): the noise is what scales
        split = [(part.residual, part.cov - part.noise_cov, part.noise_cov) for part in parts]

        def excess(log_s):
            return sum(float(r @ np.linalg.solve(C + np.exp(log_s) * N, r)) for r, C, N in split) - n

        lo = np.log(MIN_NOISE_SCALE)
        if excess(lo) <= 0.0:
            return MIN_NOISE_SCALE
        return float(np.exp(optimize.brentq(excess, lo, 0.0, xtol=1e-6)))

    def _safety_curve(self, history, ev):
        """The sampled models' returns the safe set is judged by on ``ev``'s curve: with a gain
        correction, each model's worse return at its own gain and at the one measured (the queries
        may mistake a nonlinearity, or coloured noise, for a gain error)."""
        plain = self.noise_corrected(history)
        if ev is plain or ev is not self.gain_corrected(history):
            return ev.safety_curve
        return worst_of(ev.safety_curve, plain.safety_curve)  # the same thetas: with_gain keeps them

    def _returns_at(self, history):
        """The sampled models' cost at new thetas as the safety checks judge it
        (:meth:`~mixtune.evidence.ModelEvidence.safety_cost_at`, for refined points; with a gain
        correction the worse of both gains), or ``None``."""
        state = self.state(history)
        ev, plain = (None, None) if state is None else (state.model, self.noise_corrected(history))
        if ev is None or ev is plain or state.pooled:
            return None if ev is None else ev.safety_cost_at
        return lambda theta: worst_of(ev.safety_cost_at(theta), plain.safety_cost_at(theta))

    def _theta_star(self, history, state: SafeState) -> np.ndarray:
        """:func:`mixtune.acquisition.theta_star` of the state, memo per history (the first query
        and the recommendation alike)."""
        from ..acquisition import theta_star

        ids = History(history).ids
        if ids not in self._memo.theta_stars:
            box = self.problem.box[0]
            spacing = (box[1] - box[0]) / max(self.options.n_candidates - 1, 1)
            # past the queries the surrogates extrapolate the model's shape: a model the plant has
            # contradicted is not taken at its word there
            rejected = bool(state.source.n_queries) and self._model_rejected(history, state.source)
            self._memo.theta_stars[ids] = theta_star(state.surrogate, state.safe, self.safety,
                                                     self._returns_at(history), spacing, extrapolated=rejected)
        return self._memo.theta_stars[ids]

    # ------------------------------------------------------------------ recommend
    def recommend(self, history, design=None) -> Recommendation | None:
        from ..surrogates import calibration

        if design is not None:  # the thesis's fusion on the same data, for comparison
            return self.fusion(history, design)
        state = self.state(history)
        if state is None:
            return None
        sur = state.surrogate
        th = self._theta_star(history, state)
        m, v = sur.predict_log(th[None, :])
        var = float(v[0])
        ev = state.model if state.pooled else self.noise_corrected(history)
        if sur.name in _TRUSTING and ev is not None:
            # a surrogate that takes the model's curve for plant data averages the models' spread
            # away (every point comes from the same models): the band keeps it
            var += ev.spread_at(th[None, :])
        if state.source.n_queries:  # as wide as the surrogate's own predictions of the queries were wrong
            h = History(history)
            var *= calibration(sur.name, state.source, _PrefixFits(self._memo.fits, h.identification_ids, h.query_ids))
        sd = float(np.sqrt(max(var, 0.0)))
        found = shape = None
        if ev is not None and ev.found_limits is not None:
            if isinstance(ev.actuator, Saturation):
                # an open side is null, not JSON's non-standard Infinity
                found = [float(x) if np.isfinite(x) else None for x in (ev.actuator.low, ev.actuator.high)]
            else:
                shape = ev.actuator.to_dict()
        return Recommendation(
            theta_star=th, predicted_cost=float(np.exp(m[0])),
            band=(float(np.exp(m[0] - 1.96 * sd)), float(np.exp(m[0] + 1.96 * sd))),
            surrogate=sur, evidence=state.evidence, surrogate_name=sur.name,
            scores={k: float(x) for k, x in state.scores.items()}, trust=dict(sur.params),
            cost_limit=state.safe.limit, safe_set=state.safe, model_checks=self.model_checks(history),
            input_limits=found, input_nonlinearity=shape, fit_warning=getattr(sur, "fit_warning_", None),
            model_replaced=None if ev is None or ev.replaced is None else
            {"declared_misfit": float(ev.replaced), "model": ev.replacement_name()},
            noise_scale=None if ev is None or ev.noise_scale == 1.0 else float(ev.noise_scale))
