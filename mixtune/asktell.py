"""The ask/tell vocabulary: what a strategy asks of the plant, what the plant told, and
what the strategy recommends.

An :class:`Experiment` is asked (an identification input, or a ``theta`` to run in
closed loop), a :class:`Record` is what the plant returned to it, a history is the
tuple of records told so far (:class:`History` reads it), and a
:class:`Recommendation` is the ``theta*`` to deploy with its predicted cost.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

__all__ = ["Kind", "State", "Experiment", "Record", "History", "Recommendation"]


class Kind(StrEnum):
    """What an experiment does on the plant."""

    #: apply an input open loop from rest (identification, ``N`` samples)
    IDENTIFY = "identify"
    #: run the policy with a ``theta`` for ``L`` steps from rest
    QUERY = "query"
    #: run a relay in closed loop around the operating point (Astrom-Hagglund), ``N`` samples
    RELAY = "relay"


class State(StrEnum):
    """Where a stored experiment stands."""

    PENDING = "pending"
    TOLD = "told"
    CANCELLED = "cancelled"


@dataclass(frozen=True)
class Experiment:
    """What a strategy asks the plant to do.

    ``kind == Kind.IDENTIFY``: apply the input ``u`` (``n_samples``) open loop from rest.
    ``kind == Kind.QUERY``: run the policy with ``theta`` for ``n_samples = L`` steps
    from rest, following ``reference``. ``kind == Kind.RELAY``: run the relay
    ``u_t = +d`` if ``r_t - y_t > h``, ``-d`` if ``r_t - y_t < -h``, else ``u_{t-1}`` (``+d``
    at the start) for ``n_samples`` steps from rest, ``theta = (d, h)`` (amplitude and
    hysteresis, :class:`~mixtune.policies.Relay`), ``reference`` the operating point.
    ``id`` is set once a study has stored it.
    """

    kind: Kind
    n_samples: int
    u: np.ndarray | None = None
    theta: np.ndarray | None = None
    reference: np.ndarray | None = None
    id: int | None = None

    def __post_init__(self):
        object.__setattr__(self, "kind", Kind(self.kind))

    def to_dict(self) -> dict:
        out = {"id": self.id, "kind": str(self.kind), "n_samples": int(self.n_samples)}
        if self.kind == Kind.IDENTIFY:
            out["u"] = np.asarray(self.u).tolist()
        else:
            out["theta"] = np.asarray(self.theta).tolist()
            out["reference"] = np.asarray(self.reference).tolist()
        if self.kind == Kind.RELAY:
            d, h = (float(x) for x in np.asarray(self.theta).reshape(-1)[:2])
            out |= {"amplitude": d, "hysteresis": h,
                    "rule": f"u_t = u_offset + {d:g} if r_t - y_t > {h:g}, u_offset - {d:g} if r_t - y_t < -{h:g}, "
                            "else u_(t-1); start at u_offset + amplitude"}
        return out


@dataclass(frozen=True)
class Record:
    """A told experiment: what was asked and what the plant returned."""

    id: int
    kind: Kind
    n_samples: int
    u: np.ndarray
    y: np.ndarray
    theta: np.ndarray | None = None
    reference: np.ndarray | None = None

    def __post_init__(self):
        object.__setattr__(self, "kind", Kind(self.kind))


class History:
    """Read a history (a tuple of :class:`Record`, in the order they were told)."""

    __slots__ = ("records",)

    def __init__(self, records):
        self.records = tuple(records)

    @property
    def ids(self) -> tuple[int, ...]:
        return tuple(r.id for r in self.records)

    @property
    def identification(self) -> tuple[Record, ...]:
        return tuple(r for r in self.records if r.kind == Kind.IDENTIFY)

    @property
    def queries(self) -> tuple[Record, ...]:
        return tuple(r for r in self.records if r.kind == Kind.QUERY)

    @property
    def relays(self) -> tuple[Record, ...]:
        return tuple(r for r in self.records if r.kind == Kind.RELAY)

    @property
    def identification_ids(self) -> tuple[int, ...]:
        return tuple(r.id for r in self.identification)

    @property
    def query_ids(self) -> tuple[int, ...]:
        return tuple(r.id for r in self.queries)

    @property
    def n_identification_samples(self) -> int:
        return sum(r.n_samples for r in self.identification)


@dataclass
class Recommendation:
    """The deployed ``theta*``, its predicted cost and a 95 % band, with the fit behind them.

    ``surrogate`` is the fitted predictor of the plant's cost, a
    :class:`~mixtune.surrogates.CostModel` (a :class:`~mixtune.fusion.FusionGP` or a
    :class:`~mixtune.surrogates.Surrogate`); ``evidence`` the points it was fitted to. The other
    fields are what the safe sequential strategy adds, ``None`` or empty otherwise.
    """

    theta_star: np.ndarray
    predicted_cost: float
    band: tuple[float, float]
    surrogate: object
    evidence: object
    #: name of the surrogate chosen, its selection scores and learned trust parameters
    surrogate_name: str | None = None
    scores: dict = field(default_factory=dict)
    trust: dict = field(default_factory=dict)
    #: the cost limit of the safe set and the safe set itself (a :class:`~mixtune.acquisition.SafeSet`)
    cost_limit: float | None = None
    safe_set: object | None = None
    #: what the plant's queries say of the model (:class:`~mixtune.checks.ModelChecks`)
    model_checks: object | None = None
    #: actuator limits found by the strategy, ``[low, high]`` (an open side is ``None``)
    input_limits: list | None = None
    #: another static input nonlinearity the strategy found, e.g. ``{"kind": "cubic", "a": 0.5}``
    #: (:meth:`mixtune.plants.Cubic.to_dict`, :meth:`mixtune.plants.DeadZone.to_dict`)
    input_nonlinearity: dict | None = None
    #: when the flexible reference replaced a declared model that missed its identification data
    #: (``reference_model``): ``{"declared_misfit": m, "model": what replaced it}``
    model_replaced: dict | None = None
    #: when the queries' outputs were quieter than the model's noise (``noise_correction``): the
    #: factor the models' output noise variance was taken times
    noise_scale: float | None = None
    #: why a hyperparameter fit behind the recommendation did not converge, if it did not
    fit_warning: str | None = None

    def to_dict(self) -> dict:
        out = {"theta_star": np.asarray(self.theta_star).tolist(), "predicted_cost": float(self.predicted_cost),
               # a side that overflowed is null, not JSON's non-standard Infinity
               "band": [float(b) if np.isfinite(b) else None for b in self.band]}
        if self.surrogate_name is not None:
            out.update(surrogate=self.surrogate_name, scores=self.scores, trust=self.trust,
                       cost_limit=self.cost_limit,
                       safe_interval=None if self.safe_set is None else self.safe_set.interval())
        if self.model_checks is not None:
            out["model_checks"] = self.model_checks.to_dict()
        if self.input_limits is not None:
            out["input_limits"] = self.input_limits
        if self.input_nonlinearity is not None:
            out["input_nonlinearity"] = self.input_nonlinearity
        if self.model_replaced is not None:
            out["model_replaced"] = self.model_replaced
        if self.noise_scale is not None:
            out["noise_scale"] = float(self.noise_scale)
        if self.fit_warning is not None:
            out["fit_warning"] = self.fit_warning
        return out
