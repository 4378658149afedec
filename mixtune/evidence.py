"""The model-based evidence of a history: the identified model, its samples, the actuator
in front of it and the model-based cost curve, as one object.

:class:`ModelEvidence` is built once per set of identification records (or once for a
simulator the user already has) and derives every random draw it makes from the seed
streams it is given, so that the same records and seed give the same object in any
process. The strategies (:mod:`mixtune.strategies`) read it; nothing else is cached
about the model.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .checks import MAX_MISFIT, NOISE_REFERENCE, larger_noise, misfit_of, noise_dof
from .errors import MixtuneError
from .estimate import ModelBasedCost, model_based_cost
from .fusion import LOG_DESIGN, FusionGP
from .problem import TuningProblem
from .simulators import simulator_cost
from .sysid.base import clone

__all__ = ["ModelEvidence", "LOCAL_ROUNDS", "QUERY_VARIANCE_RUNS", "RESIDUAL_AR_ORDER", "SEARCH_LEVEL", "model_spread", "worst_of"]

#: Local refinement of the model-based design for d > 1: rounds x (half-width as a share of
#: Theta's sides); each round adds 2^(d + 3) Sobol points around the current minimiser.
LOCAL_ROUNDS = (0.125, 0.04)

#: Noisy runs of the identified model per query for its run-to-run variance
#: (:meth:`ModelEvidence.run_variance`).
QUERY_VARIANCE_RUNS = 200

#: Largest order of the autoregressive picture of the identification residual
#: (:meth:`ModelEvidence.residual_noise`), and the steps its draws run before they are kept.
RESIDUAL_AR_ORDER = 10
RESIDUAL_AR_BURN = 200
#: The lags of the residual's cross-correlation with the input that tell noise from model error
#: (:meth:`ModelEvidence.noise_coloured`; the customary 25 of residual analysis), and the level of
#: that test: a residual that follows the input at this level is not taken for coloured noise.
CROSS_CORRELATION_LAGS = 25
INDEPENDENCE_LEVEL = 0.05

#: Variance of ``log J`` over the sampled models below which they predict the same cost (float
#: rounding of identical returns): the plant's dynamics do not enter it.
SAME_COST = 1e-12


def _join(a: ModelBasedCost, b: ModelBasedCost) -> ModelBasedCost:
    """Two model-based costs of the same sampled models at different thetas, as one."""
    return ModelBasedCost(theta=np.concatenate([a.theta, b.theta]), mean=np.concatenate([a.mean, b.mean]),
                          var=np.concatenate([a.var, b.var]), returns=np.concatenate([a.returns, b.returns], axis=1),
                          unstable_fraction=np.concatenate([a.unstable_fraction, b.unstable_fraction]),
                          open_loop_unstable_fraction=a.open_loop_unstable_fraction, noise=a.noise,
                          outside_fraction=None if a.outside_fraction is None
                          else np.concatenate([a.outside_fraction, b.outside_fraction]))


def worst_of(base: ModelBasedCost, *others: ModelBasedCost) -> ModelBasedCost:
    """``base`` with each sampled model's worst return (and the largest unstable and outside
    fractions) over it and ``others``: costs of the same sampled models on the same thetas, each
    under another gain; NaN (a loop that blew up) loses to a finite return."""
    from dataclasses import replace

    costs = (base, *others)
    with np.errstate(invalid="ignore"):
        worst = np.fmax.reduce(np.asarray([c.returns for c in costs], dtype=float), axis=0)
    return replace(base, returns=worst, unstable_fraction=np.max([c.unstable_fraction for c in costs], axis=0),
                   outside_fraction=None if base.outside_fraction is None
                   else np.max([c.outside_fraction for c in costs], axis=0))


def model_spread(cost) -> float:
    """Variance of ``log J`` over the sampled models at one theta (``cost``: their
    :class:`~mixtune.estimate.ModelBasedCost` there): how uncertain the model is of the plant's
    cost, as the band of a recommendation that trusts it should say."""
    r = np.log(np.maximum(np.asarray(cost.returns, dtype=float)[:, 0], 1e-300))
    return float(r.var(ddof=1)) if r.size > 1 else 0.0


#: the latest searches of this process by a digest of the estimator and the records
#: (:func:`_searched`): strategies built again on the same records search once
_SEARCHES: dict = {}
_KEPT_SEARCHES = 32


def _searched(estimator, records, search):
    """``search(estimator, u, y)`` of the records, computed once per process for the same estimator
    and records (a copy: the caller may draw from the estimator it holds)."""
    import copy
    import hashlib

    digest = hashlib.sha256(repr(sorted(estimator.get_params().items())).encode())
    for r in records:
        for x in (r.u, r.y):
            a = np.ascontiguousarray(x, dtype=float)
            digest.update(str(a.shape).encode())
            digest.update(a.tobytes())
    key = digest.hexdigest()
    if key not in _SEARCHES:
        if len(_SEARCHES) >= _KEPT_SEARCHES:
            _SEARCHES.pop(next(iter(_SEARCHES)))
        _SEARCHES[key] = search(estimator, [r.u for r in records], [r.y for r in records])
    return copy.deepcopy(_SEARCHES[key])


#: The level of the residual test (:func:`~mixtune.sysid.nonlinearity_p`) below which a linear
#: model that reproduces its data is searched behind an input nonlinearity all the same
#: (:meth:`ModelEvidence._with_actuator`): a false alarm costs the search's time, whose own
#: evidence keeps the linear model; a miss leaves the nonlinearity to the checks.
SEARCH_LEVEL = 0.2


@dataclass(eq=False)
class ModelEvidence:
    """What the identification records (or the simulator) say about the plant's cost.

    Attributes
    ----------
    problem : TuningProblem
    records : tuple of Record
        The identification records (empty with a simulator).
    estimator : fitted estimator or None
        The model, fitted behind ``actuator`` (``None`` with a simulator).
    actuator : callable or None
        The actuator the model is simulated behind: declared, found, or none.
    search : ActuatorSearch or None
        The search for an input nonlinearity, when one ran.
    samples : ModelSamples or None
        ``n_mc`` models drawn from the posterior.
    noise_seed : int or None
        The one noise draw of the sampled models' noisy runs (the same at every theta).
    simulator_seed : int or None
        The one seed of every simulator call (the same variants at every theta).
    curve : ModelBasedCost
        The model-based cost on the design (for d > 1 refined around the model's optimum).
    """

    problem: TuningProblem
    records: tuple
    estimator: object | None
    actuator: object | None
    search: object | None
    samples: object | None
    noise_seed: int | None
    simulator_seed: int | None
    curve: ModelBasedCost | None = None
    #: for d > 1, the Sobol points each round of :meth:`_local_design` added (given: not searched again)
    local_points: tuple | None = None
    _misfit: float | None = field(default=None, repr=False)
    #: the flexible references fitted to the records, by delay (:meth:`reference`)
    _references: dict = field(default_factory=dict, repr=False)
    #: what the identification residuals give, by estimator: the residuals, their autoregressive
    #: polynomial (:meth:`residual_ar`) and whether the noise is coloured (:meth:`noise_coloured`)
    _colours: dict = field(default_factory=dict, repr=False)
    _safety_curve: ModelBasedCost | None = field(default=None, repr=False)
    #: what the surrogates derive from the curve alone (:class:`mixtune.surrogates.SourceData`'s memo)
    memo: dict = field(default_factory=dict, repr=False)
    #: the declared model's :attr:`misfit` when the flexible reference replaced it
    #: (:meth:`_replace_misfitting`), else ``None``
    replaced: float | None = None
    #: whether the noise floor of :attr:`misfit` counts the output noise's colour (:meth:`noise_floor`)
    coloured_noise: bool = False
    #: the factor the output noise variance of the identification is taken times (:meth:`with_noise`)
    noise_scale: float = 1.0

    # ------------------------------------------------------------------ builders
    @classmethod
    def identify(cls, problem: TuningProblem, records, grid, models_rng, noise_rng,
                 find_limits: bool = False, local_points=None, curves=None,
                 reference_model: bool = False, coloured_noise: bool = False) -> "ModelEvidence":
        """Fit ``problem.estimator`` to ``records`` (each run from rest), look for an input
        nonlinearity if ``find_limits`` (see :meth:`_with_actuator`; ``curves`` may hold the
        result of the same records' search), with ``reference_model`` replace a model
        that still misses its data by the flexible reference when that one reproduces them
        (:meth:`_replace_misfitting`; then no nonlinearity is looked for: a linear model reproduces the
        records; ``coloured_noise``: see :meth:`noise_floor`), draw ``n_mc`` models with ``models_rng`` and evaluate the
        model-based cost on ``grid`` (for d > 1 with ``local_points``, the points an earlier
        :meth:`_local_design` of the same records found, instead of searching again; with
        ``curves``, what :meth:`kept_curves` of the same records and streams gave, instead of
        simulating the sampled models again)."""
        records = tuple(records)
        est = clone(problem.estimator).fit([problem.received(r.u) for r in records], [r.y for r in records])
        ev = linear = None
        if reference_model and find_limits and problem.actuator is None:
            # a linear model that reproduces the records is no evidence of a nonlinearity: a wrong
            # structure is replaced, not searched behind an actuator that would fit its error
            linear = cls(problem, records, est, None, None, None, None, None, local_points=local_points,
                         coloured_noise=coloured_noise)
            linear._replace_misfitting()
            ev = linear if linear.replaced is not None else None
        if ev is None:
            kept = ((curves or {}).get("model") or {}).get("search")
            actuator, est, search = cls._with_actuator(problem, records, est, find_limits, kept)
            # no limits found: the references and residuals the linear evidence fitted are these records' own
            kept = {} if linear is None or actuator is not None or est is not linear.estimator else \
                {"_references": linear._references, "_colours": linear._colours}
            ev = cls(problem, records, est, actuator, search, None, None, None, local_points=local_points,
                     coloured_noise=coloured_noise, **kept)
            if reference_model:
                ev._replace_misfitting()
        ev.samples = ev.estimator.sample(problem.n_mc, random_state=models_rng)
        ev.noise_seed = int(noise_rng.integers(2**63))
        return ev._evaluated(grid, curves)

    def _replace_misfitting(self) -> None:
        """When the model misses its identification data (:attr:`misfit` over
        :data:`~mixtune.checks.MAX_MISFIT`) and the flexible :meth:`reference` with delay 1, fitted
        to the same records behind the same actuator, reproduces them (its own misfit at most
        that), take the reference as the model; :attr:`replaced` keeps the declared model's misfit.

        A structure too small for the plant (ARX(2,2) for a fourth-order plant) or a delay longer
        than the plant's leaves a residual that no posterior sample of that structure can
        explain: its sampled models scatter around the wrong curve, and the checks reject it
        before any query. The reference (:data:`~mixtune.checks.NOISE_REFERENCE`: ARX(10, 10)
        with TC kernels, delay 1, the least a loop can be simulated with) covers both; where it
        misses too (a nonlinearity no linear model reproduces) the declared model stays."""
        if self.estimator is None or self.misfit <= MAX_MISFIT:
            return
        ref = self.reference(1)
        if ref is self.estimator:
            return
        # the reference's misfit as :attr:`misfit` defines it: its own noise is the floor
        own = misfit_of(ref, self.records, noise_variance=self.noise_floor(ref))
        if own <= MAX_MISFIT:
            self.replaced, self.estimator, self._misfit = self.misfit, ref, own

    @classmethod
    def from_simulator(cls, problem: TuningProblem, grid, seed_rng, local_points=None, curves=None) -> "ModelEvidence":
        """The simulator's variants as the model-based source (``curves``: as in :meth:`identify`)."""
        ev = cls(problem, (), None, problem.actuator, None, None, None, int(seed_rng.integers(2**63 - 1)),
                 local_points=local_points)
        return ev._evaluated(grid, curves)

    @staticmethod
    def _with_actuator(problem, records, est, find_limits, kept=None):
        """With ``find_limits`` and no declared actuator, look for a static input nonlinearity:
        limits, a dead zone or a cubic (:func:`mixtune.sysid.find_input_nonlinearity`); when the
        evidence finds one, the model fitted behind it is used as if it were declared. ``kept``:
        what :meth:`~mixtune.sysid.ActuatorSearch.kept` of the same records' search gave, taken
        instead of searching again.

        The search fits hundreds of models; it runs where the linear model misses its data
        (misfit over :data:`~mixtune.checks.MAX_MISFIT`) or where its residual depends on the
        squares and cubes of past inputs at :data:`SEARCH_LEVEL`
        (:func:`~mixtune.sysid.nonlinearity_p`): behind a dead zone a linear model's residual may
        be a fifth of the output's sd on one set of records and less on another. Its own evidence
        decides (and keeps the linear model of a linear plant)."""
        from .sysid import ActuatorSearch, find_input_nonlinearity, nonlinearity_p

        if not find_limits or problem.actuator is not None or est.log_marginal_likelihood_ is None:
            return problem.actuator, est, None
        if kept is None and misfit_of(est, records) <= MAX_MISFIT and \
                nonlinearity_p(est, [r.u for r in records], [r.y for r in records]) >= SEARCH_LEVEL:
            return None, est, None
        found = None if kept is None else ActuatorSearch.from_kept(kept, problem.estimator,
                                                                   [(r.u, r.y) for r in records], linear=est)
        if found is None:
            found = _searched(problem.estimator, records, find_input_nonlinearity)
        if found.actuator is None:
            return None, est, found
        return found.actuator, found.estimator, found

    def kept_curves(self) -> dict[str, ModelBasedCost]:
        """What :meth:`identify` and :meth:`from_simulator` take as ``curves``: the curve, and the
        safety curve once it was computed (both cost the sampled models' simulations on every point)."""
        out = {"curve": self.curve}
        if self._safety_curve is not None and self._safety_curve is not self.curve:
            out["safety"] = self._safety_curve
        return out

    def with_gain(self, gain: float) -> "ModelEvidence":
        """The same evidence with every sampled model's input gain times ``gain`` (a plant whose gain
        drifted since its identification), its curve evaluated again on the same thetas with the
        same noise draw; misfit, records and references are this evidence's."""
        return self._variant(self._samples_at_gain(gain), self.noise_scale, self.misfit)

    def with_noise(self, scale: float) -> "ModelEvidence":
        """The same evidence with the output noise variance times ``scale`` wherever the models run
        with it: the curve's noise term (evaluated again on the same thetas with the same noise
        draw), a query's run-to-run variance (:meth:`run_variance`) and the cost of a seed that
        only the noise makes (:meth:`known_cost`). For a model whose noise estimate took in an
        error it does not model, measured on the queries (:meth:`SafeSequential.noise_corrected
        <mixtune.strategies.SafeSequential.noise_corrected>`). The :attr:`misfit` is counted
        again beyond the noise floor times ``scale``: what the identification took for noise and
        the queries do not show is model error. Records and references are this evidence's."""
        if not np.isfinite(scale) or scale <= 0:
            raise MixtuneError(f"scale={scale} must be a positive number (the noise variance's factor)")
        return self._variant(self.samples, self.noise_scale * float(scale), None)

    def _variant(self, samples, noise_scale: float, misfit: float | None) -> "ModelEvidence":
        """This evidence with other sampled models or noise scale (``misfit``: ``None`` to count
        it again), its curve evaluated again."""
        ev = ModelEvidence(self.problem, self.records, self.estimator, self.actuator, self.search,
                           samples, self.noise_seed, self.simulator_seed,
                           local_points=self.local_points, _misfit=misfit, _references=self._references,
                           replaced=self.replaced, coloured_noise=self.coloured_noise, noise_scale=noise_scale)
        ev._colours = self._colours  # the identification residuals are the same records'
        ev.curve = ev.cost_at(self.curve.theta)
        return ev

    def replacement_name(self) -> str:
        """What replaced the declared model (:meth:`_replace_misfitting`), in words."""
        p = self.reference(1).get_params()
        return f"ARX({p['na']},{p['nb']}) {str(p['kernel']).upper()}, delay {p['nk']}"

    def kept_model(self) -> dict[str, np.ndarray]:
        """Which model the kept curves are of, as arrays (``replaced``: 1 when the reference replaced
        the declared model; ``search``: the actuator search's result, which another process takes
        instead of searching again): :meth:`_take` refuses curves of another model."""
        out = {"replaced": np.array([float(self.replaced is not None)])}
        if self.search is not None:
            out["search"] = self.search.kept()
        return out

    def _take(self, curves: dict, grid) -> bool:
        """Use kept ``curves`` when they were computed on this grid (and, for d > 1, these local points)."""
        replaced = np.ravel((curves.get("model") or {}).get("replaced", [0.0]))
        if (replaced.size > 0 and replaced[0] > 0) != (self.replaced is not None):
            return False  # kept before the model was replaced (or the other way round): computed again
        curve = curves.get("curve")
        theta = [np.asarray(grid, dtype=float)]
        if self.problem.box.shape[0] > 1:
            if self.local_points is None:
                return False
            theta += [np.asarray(p, dtype=float) for p in self.local_points]
        theta = np.concatenate(theta)
        if not isinstance(curve, ModelBasedCost) or not np.array_equal(curve.theta, theta):
            return False
        safety = curves.get("safety")
        if safety is not None and not (isinstance(safety, ModelBasedCost) and np.array_equal(safety.theta, theta)):
            return False
        self.curve, self._safety_curve = curve, safety
        return True

    def _evaluated(self, grid, curves=None) -> "ModelEvidence":
        if curves and self._take(curves, grid):
            return self
        mb = self.cost_at(grid)
        if self.problem.box.shape[0] > 1:
            mb = self._local_design(mb)
        self.curve = mb
        return self

    def _local_design(self, mb: ModelBasedCost) -> ModelBasedCost:
        """For d > 1, the curve refined where the model puts the optimum: a space-filling design of
        a few hundred points leaves the minimiser of a GP through them far from the minimiser of
        the model's cost."""
        from scipy.stats import qmc

        box = self.problem.box
        d = box.shape[0]
        width = box[:, 1] - box[:, 0]
        known = self.local_points
        rounds = []
        for r, share in enumerate(LOCAL_ROUNDS):
            if known is not None:
                pts = np.asarray(known[r], dtype=float)
            else:
                gp = FusionGP(box, LOG_DESIGN, n_grid=1024)
                gp.fit(mb.theta, np.maximum(mb.mean, 1e-300), mb.var)
                centre = np.asarray(gp.theta_star_, dtype=float)
                lo = np.clip(centre - share * width, box[:, 0], box[:, 1])
                hi = np.clip(centre + share * width, box[:, 0], box[:, 1])
                pts = lo + qmc.Sobol(d, seed=100 + r).random_base2(d + 3) * (hi - lo)
            rounds.append(pts)
            mb = _join(mb, self.cost_at(pts))
        self.local_points = tuple(rounds)
        return mb

    # ------------------------------------------------------------------ reading
    @property
    def identified(self) -> bool:
        return self.estimator is not None

    @property
    def found_limits(self):
        """The actuator the strategy found (not declared), or ``None``."""
        return self.actuator if self.actuator is not None and self.actuator is not self.problem.actuator else None

    def received(self, u) -> np.ndarray:
        """What the model's input is of a record's input ``u``: ``actuator(u)``."""
        return self.problem.received(u, self.actuator)

    def cost_at(self, theta) -> ModelBasedCost:
        """The model-based cost at ``theta`` (``n x d``), with the same sampled models (or
        simulator variants) and the same noise draw as the curve."""
        p = self.problem
        if self.samples is None:
            return simulator_cost(p.simulator, p.policy, theta, p.spec, p.reference_signal(), p.n_mc,
                                  self.simulator_seed)
        return self._sampled_cost(self.samples, theta)

    def _sampled_cost(self, samples, theta) -> ModelBasedCost:
        p = self.problem
        # a clipped loop has no closed-form noise term: behind a found actuator each model runs once
        # with its own noise (``noise='sample'``), so that its returns scatter as a query's do
        noise = p.mb_noise if self.found_limits is None else "sample"
        return model_based_cost(samples, p.policy, theta, p.spec, p.reference_signal(), noise=noise,
                                noise_variance=self.estimator.unbiased_output_noise_variance_ * self.noise_scale,
                                actuator=self.actuator,
                                random_state=self.noise_seed, output_limits=p.output_limits)

    def safety_cost_at(self, theta) -> ModelBasedCost:
        """The model-based cost at ``theta`` (``n x d``) that the safety checks judge: each sampled
        model's worst return over its input gain times ``1 - m``, ``1`` and ``1 + m``, with ``m``
        the :attr:`misfit` (at most 1); the mean and variance are :meth:`cost_at`'s.

        The sampled models only scatter as far as the model's structure lets them. A model that
        misses its own identification data by ``m`` of the output's sd cannot tell the plant from
        one whose gain differs from its own by ``m`` (a gain error ``g - 1`` leaves a simulation
        residual of ``(g - 1) y``), and near the loop's stability margin that difference decides
        whether a query is ruinous. With a simulator, or a model that reproduces its data, this is
        :meth:`cost_at` (``m = 0``)."""
        return self._at_worst_gain(self.cost_at(theta), theta)

    def _at_worst_gain(self, cost: ModelBasedCost, theta) -> ModelBasedCost:
        """``cost`` (:meth:`cost_at` at ``theta``) with each sampled model's worst return over the
        gains of :meth:`safety_cost_at`."""
        m = min(self.misfit, 1.0)
        if self.samples is None or m <= 0.0:
            return cost
        return worst_of(cost, *(self._sampled_cost(self._samples_at_gain(g), theta) for g in (1.0 - m, 1.0 + m)))

    def _samples_at_gain(self, gain: float):
        """The sampled models with their input gain (the ``b`` polynomial) times ``gain``."""
        from dataclasses import replace

        params = np.array(self.samples.parameters, dtype=float)
        params[:, self.samples.orders.slices()["b"]] *= float(gain)
        return replace(self.samples, parameters=params)

    @property
    def safety_curve(self) -> ModelBasedCost:
        """:meth:`safety_cost_at` on the curve's thetas (computed once)."""
        if self._safety_curve is None:
            plain = self.samples is None or self.misfit <= 0.0
            self._safety_curve = self.curve if plain else self._at_worst_gain(self.curve, self.curve.theta)
        return self._safety_curve

    def spread_at(self, theta) -> float:
        """Variance of ``log J`` at one ``theta`` (``1 x d``) that the model is unsure of the plant's
        cost by, as the band of a recommendation that trusts it should say: the variance over the
        sampled models, plus that of the noise variance they were given (:meth:`noise_level_cov`).
        Where noise makes much of the cost (a derivative term), this is the larger of the two."""
        spread = model_spread(self.cost_at(theta))
        if self.samples is None:  # a simulator's noise is the user's, not an estimate
            return spread
        return spread + float(self.noise_level_cov(theta)[0, 0])

    def noise_level_cov(self, theta, dof: float | None = None) -> np.ndarray:
        """Covariance of ``log J`` at the thetas (``n x d``) that the sampled models share through
        the one noise variance they run with.

        That variance is estimated from the identification records with ``dof`` degrees of freedom
        (default :func:`~mixtune.checks.noise_dof`: the samples less the fit's effective
        parameters), so with relative variance ``2 / dof`` (a chi-square's); a model's cost grows
        with it linearly (``J = J_0 + k sigma^2``), so ``log J`` at theta ``i`` inherits
        ``s_i s_j 2 / dof`` with ``s_i`` the noise's share of the models' mean cost there. Zero
        for a simulator, whose noise is the user's."""
        theta = np.atleast_2d(np.asarray(theta, dtype=float))
        if self.samples is None:
            return np.zeros((theta.shape[0], theta.shape[0]))
        p = self.problem
        total = np.asarray(self.cost_at(theta).returns, dtype=float)
        free = np.asarray(model_based_cost(self.samples, p.policy, theta, p.spec, p.reference_signal(), noise="none",
                                           actuator=self.actuator).returns, dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            share = np.clip(1.0 - free / total, 0.0, 1.0)
        share = np.array([float(np.mean(c[np.isfinite(c)])) if np.isfinite(c).any() else 0.0 for c in share.T])
        dof = noise_dof(self.estimator) if dof is None else float(dof)
        return np.outer(share, share) * 2.0 / dof

    @property
    def misfit(self) -> float:
        """The model's error on its identification data beyond the noise: the simulation residual
        variance less a flexible model's noise estimate (:data:`~mixtune.checks.NOISE_REFERENCE`
        fitted to the same records, behind the actuator in use), over the output variance, as an
        sd ratio (0 without an identified model).

        The plain residual ratio counts the noise as model error: on clipped, low-output records
        a model behind the true limits would look biased for the noise floor alone. The floor is
        taken times :attr:`noise_scale`."""
        if self.estimator is None:
            return 0.0
        if self._misfit is None:
            ref = self.reference(getattr(self.estimator, "nk", 1))
            self._misfit = misfit_of(self.estimator, self.records,
                                     noise_variance=self.noise_floor(ref) * self.noise_scale)
        return self._misfit

    def noise_floor(self, reference) -> float:
        """The output noise variance under the misfit (:attr:`misfit`): the innovation variance of
        a flexible ``reference`` fitted to the records, or where the noise is coloured
        (:meth:`noise_coloured`) the larger of that and the simulation residual of the reference
        with no delay (:meth:`reference`).

        The innovation variance is the output noise's variance when that noise is white; coloured
        noise (a drifting sensor, a disturbance through slow dynamics) has a larger variance than
        its innovations, and the simulation residual of a flexible model that reproduces the
        plant's dynamics is that variance, colour included. With no delay, so that a wrong one
        cannot pass its error off as noise."""
        floor = float(reference.noise_variance_)
        return max(floor, float(self.reference(0).output_noise_variance_)) if self.noise_coloured() else floor

    def noise_coloured(self) -> bool:
        """Whether the output noise is taken as coloured (with :attr:`coloured_noise` only): the
        residual of the flexible reference with no delay is coloured and independent of the input
        that made it, as noise is and model error is not. The two tests of residual analysis, at
        :data:`INDEPENDENCE_LEVEL`, over the lags up to ``M`` (:data:`CROSS_CORRELATION_LAGS`, at
        most half a record; Ljung, *System Identification*, 1999, section 16.6): whiteness,
        ``N sum_(k=1..M) r_ee(k)^2`` against ``chi2(M)``, must be rejected (and :meth:`residual_ar`
        pick an order above 0), independence, ``N sum_(k=0..M) r_eu(k)^2`` against ``chi2(M + 1)``,
        must not. A slow pole the reference misses leaves a coloured residual too, but one that
        follows the input; taking it for noise would hide the misfit. AIC alone takes a white
        residual of a short record for coloured now and then, and a white plant judged by a
        correlation it does not have fails the checks."""
        if not self.coloured_noise or self.estimator is None:
            return False
        key = ("noise_coloured",)
        if key not in self._colours:
            from scipy import stats

            ref = self.reference(0)
            coloured = self.residual_ar(ref).size > 1
            if coloured:
                m = min(CROSS_CORRELATION_LAGS, min(r.y.size for r in self.records) // 2)
                cross, auto, ee, uu = np.zeros(m + 1), np.zeros(m + 1), 0.0, 0.0
                for u, e in self._residuals(ref):
                    cross += [float(e[k:] @ u[:u.size - k]) for k in range(m + 1)]
                    auto += [float(e[k:] @ e[:e.size - k]) for k in range(m + 1)]
                    ee, uu = ee + float(e @ e), uu + float(u @ u)
                n = sum(r.y.size for r in self.records)
                follows = stats.chi2.sf(n * float(np.sum(cross**2)) / max(ee * uu, 1e-300), m + 1)
                white = stats.chi2.sf(n * float(np.sum((auto[1:] / max(ee, 1e-300)) ** 2)), m)
                coloured = bool(white < INDEPENDENCE_LEVEL <= follows)
            self._colours[key] = coloured
        return self._colours[key]

    def known_cost(self, theta) -> tuple[float, float] | None:
        """``(log J, variance)`` of the plant's cost at one ``theta`` (``1 x d``) where it does not
        depend on the plant's dynamics: every sampled model predicts the same return there (the
        open loop: no input reaches the plant), so only the output noise makes it. ``None``
        elsewhere, behind a found actuator (each model runs with its own noise draw) and without
        identified models.

        The noise is not the model's own (a model that misses its data takes its error for noise)
        but a flexible reference's, :data:`~mixtune.checks.NOISE_REFERENCE` with no delay (so that
        a wrong delay cannot bias it), fitted to the same records: the larger of its simulation
        residual over the residual degrees of freedom (the output noise at rest, its colour
        included) and its innovation variance. The variance is the noise's share of the cost
        squared times the variance of the noise estimate's log (a chi-square's on the ``n - p``
        residual degrees of freedom, ``2 / (n - p)``, ``p`` the fit's effective parameters), plus
        the squared log ratio of the cost under its two noise estimates."""
        if self.samples is None or self.found_limits is not None:
            return None
        theta = np.asarray(theta, dtype=float).reshape(1, -1)
        returns = np.asarray(self.cost_at(theta).returns, dtype=float)[:, 0]
        if returns.size < 2 or not np.all(np.isfinite(returns)) or np.any(returns <= 0):
            return None
        if np.log(returns).var(ddof=1) > SAME_COST:
            return None
        p, sigma2 = self.problem, float(self.estimator.unbiased_output_noise_variance_) * self.noise_scale
        if sigma2 <= 0.0:
            return None
        ref = self.reference(0)
        noise = tuple(self.noise_scale * float(v) for v in (ref.noise_variance_, ref.unbiased_output_noise_variance_))
        total = float(returns.mean())
        free = float(model_based_cost(self.samples, p.policy, theta, p.spec, p.reference_signal(), noise="none",
                                      actuator=self.actuator).returns[0, 0])
        costs = [free + (total - free) * v / sigma2 for v in noise]
        if min(costs) <= 0.0:
            return None
        known = max(costs)
        share = 1.0 - free / known
        n = sum(len(r.y) for r in self.records)
        dof = max(n - ref.effective_parameters_, 1.0)
        var_log_noise = 2.0 / dof  # the noise variance's log: a chi-square's spread
        var = share**2 * var_log_noise + float(np.log(max(costs) / min(costs))) ** 2
        return float(np.log(known)), float(var)

    def reference(self, nk: int = 0):
        """A flexible model of the identification records, :data:`~mixtune.checks.NOISE_REFERENCE`
        with delay ``nk``, fitted behind the actuator in use: the plant's noise (``nk = 0``: no
        delay, so that a wrong one cannot bias it) and its closed loop's spread (``nk = 1``, the
        least a loop can be simulated with) where the identified model misses its data."""
        if nk not in self._references:
            est = self.estimator
            if type(est) is type(NOISE_REFERENCE) and est.get_params() == {**NOISE_REFERENCE.get_params(), "nk": nk}:
                self._references[nk] = est  # the problem's own estimator is the reference, fitted to the same inputs
            else:
                self._references[nk] = clone(NOISE_REFERENCE, nk=nk).fit([self.received(r.u) for r in self.records],
                                                                          [r.y for r in self.records])
        return self._references[nk]

    def _residuals(self, est) -> list[tuple[np.ndarray, np.ndarray]]:
        """``(input received, simulation residual of est)`` of every identification record (memo per estimator)."""
        key = ("residuals", id(est))
        if key not in self._colours:
            out = []
            for r in self.records:
                u = self.received(r.u)
                out.append((u, np.asarray(r.y, dtype=float) - est.simulate(u)))
            self._colours[key] = out
        return self._colours[key]

    def residual_ar(self, estimator=None) -> np.ndarray:
        """The autoregressive polynomial ``[1, -a_1, ..., -a_p]`` of the identification's simulation
        residual: Yule-Walker on the residual of every record, the order by AIC up to
        :data:`RESIDUAL_AR_ORDER` (``[1]``: white). ``estimator``: whose residual (default: the
        identified model's)."""
        from scipy.linalg import solve_toeplitz

        est = self.estimator if estimator is None else estimator
        key = ("residual_ar", id(est))
        if key not in self._colours:
            res = [e - e.mean() for _, e in self._residuals(est) if e.size > 1]
            n = sum(e.size for e in res)
            order = min(RESIDUAL_AR_ORDER, max(n // 10, 0))
            acov = np.array([sum(float(e[k:] @ e[:e.size - k]) for e in res) / n for k in range(order + 1)])
            a, best = np.zeros(0), np.inf
            if acov[0] > 0:
                for p in range(order + 1):
                    coef = solve_toeplitz(acov[:p], acov[1:p + 1]) if p else np.zeros(0)
                    innovation = acov[0] - float(coef @ acov[1:p + 1])
                    if innovation <= 0 or not np.all(np.abs(np.roots(np.r_[1.0, -coef])) < 1):
                        break
                    aic = n * np.log(innovation) + 2 * p
                    if aic < best:
                        a, best = coef, aic
            self._colours[key] = np.r_[1.0, -a]
        return self._colours[key]

    def noise_correlation(self, n: int, estimator=None) -> np.ndarray:
        """The ``n x n`` correlation of output noise coloured as the identification's simulation
        residual (:meth:`residual_ar`; ``estimator``: whose residual), stationary: the identity
        where the residual is white."""
        from scipy.linalg import toeplitz
        from scipy.signal import lfilter

        den = self.residual_ar(estimator)
        if den.size == 1:
            return np.eye(int(n))
        h = lfilter([1.0], den, np.r_[1.0, np.zeros(int(n) + 4 * RESIDUAL_AR_BURN)])
        acov = np.array([float(h[:h.size - k] @ h[k:]) for k in range(int(n))])
        return toeplitz(acov / acov[0])

    def residual_noise(self, rng, shape, estimator=None) -> np.ndarray:
        """Output noise shaped like the identification's simulation residual: the autoregressive
        process of :meth:`residual_ar`, scaled to the larger of the model's two noise variances
        (times :attr:`noise_scale`), drawn from its stationary distribution; ``shape`` ends with
        the time axis. ``estimator``: whose residual (default: the identified model's)."""
        from scipy.signal import lfilter

        est = self.estimator if estimator is None else estimator
        den = self.residual_ar(est)
        # the AR's variance per unit innovation, from its impulse response
        burn = RESIDUAL_AR_BURN if den.size > 1 else 0
        h = lfilter([1.0], den, np.r_[1.0, np.zeros(4 * RESIDUAL_AR_BURN)])
        sd = np.sqrt(larger_noise(est) * self.noise_scale / float(h @ h))
        w = sd * rng.standard_normal(tuple(shape[:-1]) + (shape[-1] + burn,))
        return lfilter([1.0], den, w, axis=-1)[..., burn:]

    def run_variance(self, q_theta, rng, reference: bool = False) -> np.ndarray:
        """Variance of one run's return at each theta: :data:`QUERY_VARIANCE_RUNS` runs of the
        identified (posterior mean) model through the same loop and cost, with output noise of the
        larger of its simulation residual and innovation variance, coloured as the residual is
        (:meth:`residual_noise`). ``reference``: runs of the flexible :meth:`reference` instead,
        for a model that misses its data (whose residual is model error, not noise)."""
        est = self.reference(1) if reference else self.estimator
        e = self.residual_noise(rng, (QUERY_VARIANCE_RUNS, q_theta.shape[0], self.problem.spec.L), est)
        return np.nan_to_num(self._returns(est, q_theta, e).var(axis=0, ddof=1), nan=0.0, posinf=0.0)

    def reference_return(self, theta) -> np.ndarray:
        """The noise-free return at each theta (``n x d``) of the flexible :meth:`reference` with
        delay 1, behind the actuator in use (NaN or inf where its loop blows up)."""
        return np.ravel(self._returns(self.reference(1), theta))

    def _returns(self, est, theta, noise=None) -> np.ndarray:
        """Returns of ``est``'s (posterior mean) loop at ``theta`` under output ``noise``."""
        from .closed_loop import simulate

        p = self.problem
        num, den = est.input_polynomials()
        tr = simulate(num, den, p.policy, theta, p.spec.L, p.reference_signal(), noise=noise, actuator=self.actuator)
        with np.errstate(over="ignore", invalid="ignore"):
            return p.spec.returns(p.spec.stage_costs(tr.y, tr.u, tr.r))
