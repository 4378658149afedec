"""Study configuration in TOML, validated by pydantic (unknown keys are refused).

:func:`load_config` reads a file and raises :class:`~mixtune.errors.MixtuneError`
with one line naming the key at fault; :data:`TEMPLATE` is the commented example
that ``mixtune study template`` prints.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Annotated, Literal, Union

import numpy as np
from pydantic import (AfterValidator, BaseModel, ConfigDict, Field, ValidationError, ValidationInfo, field_validator,
                      model_validator)

from ..errors import MixtuneError

__all__ = ["StudyConfig", "load_config", "parse_config", "upgrade_stored", "TEMPLATE", "POLICY_NAMES"]

#: Config names of the policies and the classes they build.
POLICY_NAMES = {"thesis-integrator": "thesis-integrator", "integrator": "integrator", "p": "proportional",
                "pi": "pi", "pid": "pid"}


#: Largest magnitude of a signal-valued key (reference, input amplitude): its square must not overflow.
MAX_SIGNAL = 1e150
#: Largest budget a study may hold: the samples of a study are kept in memory and in the store.
MAX_SAMPLES = 10_000_000
#: Largest number of sampled models: their returns at every candidate are held in memory.
MAX_MODELS = 100_000


def _signal(value: float) -> float:
    if abs(value) > MAX_SIGNAL:
        raise MixtuneError(f"must lie within +-{MAX_SIGNAL:g}: its square (a cost) would overflow")
    return value


def _ordered(section, low_key: str, high_key: str):
    """``section``, once its optional bounds ``low_key`` < ``high_key`` (when both are given)."""
    low, high = getattr(section, low_key), getattr(section, high_key)
    if low is not None and high is not None and not low < high:
        raise MixtuneError(f"{low_key} = {low} must be below {high_key} = {high}")
    return section


#: A number in the rig's signal units: finite, and small enough that its square is too.
Signal = Annotated[float, AfterValidator(_signal)]


class _Section(BaseModel):
    # strict: true is not 1 and "3" is not 3; no NaN or inf anywhere
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


class Task(_Section):
    """Return (5.35): window ``T``, query length ``L``, the reference: a number (a step from t = 0)
    or a list of ``L`` numbers (a profile); ``u_weight``: the input's weight in the stage cost."""

    T: int = Field(gt=0, le=MAX_SAMPLES)
    L: int = Field(gt=0, le=MAX_SAMPLES)
    reference: Signal | list[Signal] = 1.0
    #: the stage cost is (y_t - r_t)^2 + u_weight (u_t - u_offset)^2
    u_weight: float = Field(default=0.0, ge=0, le=MAX_SIGNAL)

    @model_validator(mode="after")
    def _window_fits(self):
        if self.L < self.T:
            raise MixtuneError(f"L = {self.L} must be >= T = {self.T}: a query must hold at least one window")
        if isinstance(self.reference, list) and len(self.reference) != self.L:
            raise MixtuneError(f"reference has {len(self.reference)} values but a query holds L = {self.L} samples; "
                               "give one number (a step) or L numbers (a profile)")
        return self

    def deviation(self, y_offset: float = 0.0):
        """The reference as a deviation from ``y_offset``: a number or an array of ``L``."""
        r = np.asarray(self.reference, dtype=float) - y_offset
        return float(r) if r.ndim == 0 else r


class Budget(_Section):
    n_tot: int = Field(gt=0, le=MAX_SAMPLES)


class PolicySection(_Section):
    name: Literal["thesis-integrator", "integrator", "p", "pi", "pid"]


class ThetaBox(_Section):
    low: list[float] = Field(min_length=1)
    high: list[float] = Field(min_length=1)

    @model_validator(mode="after")
    def _ordered(self):
        if len(self.low) != len(self.high):
            raise MixtuneError(f"low has {len(self.low)} entries but high has {len(self.high)}; give one per parameter")
        if not all(np.isfinite(self.low + self.high)):
            raise MixtuneError("low and high must be finite numbers")
        bad = [i for i, (a, b) in enumerate(zip(self.low, self.high)) if not a < b]
        if bad:
            raise MixtuneError(f"low must be below high in every entry (entry {bad[0]}: low = {self.low[bad[0]]}, "
                             f"high = {self.high[bad[0]]}); swap them")
        return self


class _StrategyBase(_Section):
    def build(self, problem, safety, seed, n_identify: int):
        raise NotImplementedError  # pragma: no cover - abstract


class AutoStrategy(_StrategyBase):
    """``auto``: identify, then safe sequential queries and a fusion that learns how far to trust the model."""

    name: Literal["auto"] = "auto"
    n_identify: int | None = Field(default=None, ge=0)
    acquisition: Literal["lcb", "logei", "model-density", "kg"] = "lcb"
    surrogates: list[Literal["data", "discrepancy", "cokriging", "two-task"]] | None = Field(default=None, min_length=1)
    model_check: Literal["outputs", "costs"] = "outputs"
    check_level: float = Field(default=0.05, gt=0, lt=1)
    trust: Literal["checks", "weighed", "guarded"] = "checks"
    confirm: Literal["queries", "tested"] = "queries"
    reference_veto: bool = True
    reference_model: bool = True
    gain_correction: bool = True
    noise_correction: bool = False
    pool_queries: bool = False
    coloured_noise: bool = True

    def build(self, problem, safety, seed, find_limits: bool = True):
        from ..strategies import SafeOptions, SafeSequential, default_n_mb

        extra = {} if self.surrogates is None else {"surrogates": tuple(self.surrogates)}
        options = SafeOptions(acquisition=self.acquisition, check_level=self.check_level, trust=self.trust,
                              confirm=self.confirm, check="trajectory" if self.model_check == "outputs" else "cost",
                              find_limits=find_limits, reference_veto=self.reference_veto,
                              reference_model=self.reference_model, gain_correction=self.gain_correction,
                              noise_correction=self.noise_correction, pool_queries=self.pool_queries,
                              coloured_noise=self.coloured_noise, **extra)
        n_mb = default_n_mb(problem.n_total, problem.spec.L) if self.n_identify is None else self.n_identify
        return SafeSequential(problem, n_mb=n_mb, options=options, safety=safety, seed=seed)


class MixedStrategy(_StrategyBase):
    """``mixed``: identify with ``n_tot - n_queries L`` samples, then ``n_queries`` uniform queries."""

    name: Literal["mixed"]
    n_queries: int = Field(ge=1)

    def build(self, problem, safety, seed, find_limits: bool = True):
        from ..strategies import make_strategy

        return make_strategy("mixed", problem, seed=seed, n_queries=self.n_queries)


class PlainStrategy(_StrategyBase):
    """``model-based`` (all to identification), ``model-free`` (all to uniform queries), ``bo``
    (Bayesian optimisation on the plant), ``safeopt`` (safe BO on the plant, from ``[safety]``'s
    safe theta and cost limit), ``simc`` (the SIMC PI rule on the model identified with it all)."""

    name: Literal["model-based", "model-free", "bo", "safeopt", "simc"]

    def build(self, problem, safety, seed, find_limits: bool = True):
        from ..strategies import make_strategy

        if self.name == "safeopt":
            return make_strategy("safeopt", problem, seed=seed, safety=safety)
        return make_strategy({"bo": "bo-plant"}.get(self.name, self.name), problem, seed=seed)


class RelayStrategy(_StrategyBase):
    """``relay``: a relay experiment of ``n_tot - L`` samples around the operating point, the
    Ziegler-Nichols PI of its ultimate gain and period, one query of that PI."""

    name: Literal["relay"]
    #: the relay's amplitude d around u_offset (input units; default [identification] amplitude)
    amplitude: Signal | None = Field(default=None, gt=0)
    #: its hysteresis h (output units; above the output noise, or the relay chatters)
    hysteresis: Signal = Field(default=0.0, ge=0)

    def build(self, problem, safety, seed, find_limits: bool = True):
        from ..strategies import make_strategy

        return make_strategy("relay", problem, seed=seed, amplitude=self.amplitude, hysteresis=self.hysteresis)


StrategySection = Annotated[Union[AutoStrategy, MixedStrategy, PlainStrategy, RelayStrategy],
                            Field(discriminator="name")]


class SafetySection(_Section):
    """Which queries the ``auto`` strategy may ask for (see :class:`mixtune.acquisition.Safety`);
    ``output_low``/``output_high``: the output's limits in raw units."""

    safe_theta: list[float] | None = None
    limit_factor: float = Field(default=2.0, gt=1)
    limit: float | None = Field(default=None, gt=0)
    alpha: float = Field(default=0.05, ge=0, le=1)
    beta: float = Field(default=2.0, ge=0)
    output_low: Signal | None = None
    output_high: Signal | None = None

    @model_validator(mode="after")
    def _output_ordered(self):
        return _ordered(self, "output_low", "output_high")

    def output_limits(self, y_offset: float = 0.0):
        """``(low, high)`` as deviations from ``y_offset`` (an absent side is infinite), or ``None``."""
        if self.output_low is None and self.output_high is None:
            return None
        lo = -np.inf if self.output_low is None else self.output_low - y_offset
        hi = np.inf if self.output_high is None else self.output_high - y_offset
        return lo, hi

    def safety(self):
        from ..acquisition import Safety

        return Safety(safe_theta=None if self.safe_theta is None else tuple(self.safe_theta),
                      limit_factor=self.limit_factor, limit=self.limit, alpha=self.alpha, beta=self.beta)


class IdentificationSection(_Section):
    """The identification input (:class:`mixtune.excitation.Excitation`), ``low``/``high`` in raw units."""

    input: Literal["gaussian", "prbs", "multisine"] = "gaussian"
    #: the standard deviation (gaussian), the level (prbs), the peak (multisine)
    amplitude: Signal = Field(default=1.0, gt=0)
    low: Signal | None = None
    high: Signal | None = None

    @model_validator(mode="after")
    def _bounds(self):
        return _ordered(self, "low", "high")


class ModelSection(_Section):
    structure: Literal["fir", "arx", "armax", "oe", "bj"] = "arx"
    kernel: Literal["tc", "dc", "di", "ss", "none"] = "tc"
    na: int | None = Field(default=10, ge=0)
    nb: int | None = Field(default=10, ge=1)
    nk: int = Field(default=1, ge=1)
    n: int | None = Field(default=None, ge=1)
    nc: int | None = Field(default=None, ge=0)
    nd: int | None = Field(default=None, ge=0)
    nf: int | None = Field(default=None, ge=0)
    n_mc: int = Field(default=1000, ge=2, le=MAX_MODELS)
    grid_points: int = Field(default=6, ge=2)
    #: an alias of [identification] amplitude with input = "gaussian"
    input_std: Signal | None = Field(default=None, gt=0)
    #: default: "exact", or "none" with input_limits (the clipped loop has no closed-form noise
    #: term; "sample": one noisy run per sampled model)
    mb_noise: Literal["exact", "none", "sample"] | None = None
    #: the actuator's limits ``[low, high]``; "find" (auto's default): searched for by the
    #: marginal likelihood when the linear model misses its data; "none": the input is not clipped
    input_limits: list[float] | Literal["find", "none"] | None = None

    @field_validator("input_limits", mode="before")
    @classmethod
    def _limits_or_find(cls, value):
        if isinstance(value, str) and value not in ("find", "none"):
            raise MixtuneError('must be [low, high] (two numbers), "find" or "none"')
        return value

    @model_validator(mode="after")
    def _limits(self):
        if self.input_limits is None or isinstance(self.input_limits, str):
            return self
        if len(self.input_limits) != 2:
            raise MixtuneError(f"input_limits = {self.input_limits} must be [low, high] (two numbers), \"find\" or "
                               "\"none\"")
        low, high = self.input_limits
        if not (np.isfinite(low) and np.isfinite(high) and low < high):
            raise MixtuneError(f"input_limits = {self.input_limits} must be [low, high], finite, with low < high")
        if self.mb_noise == "exact":
            raise MixtuneError('mb_noise = "exact" needs a linear loop; with input_limits leave mb_noise out '
                               'or set it to "none"')
        return self

    @property
    def declared(self) -> bool:
        """Whether the actuator's limits are declared (not absent, not to be found)."""
        return self.input_limits is not None and not isinstance(self.input_limits, str)

    @property
    def noise(self) -> str:
        return self.mb_noise or ("none" if self.declared else "exact")

    def actuator(self, u_offset: float = 0.0):
        """The declared limits as a :class:`~mixtune.plants.Saturation` of the deviation from ``u_offset``."""
        from ..plants import Saturation

        return Saturation(*(x - u_offset for x in self.input_limits)) if self.declared else None


class PrototypePlant(_Section):
    kind: Literal["prototype"]
    noise_variance: float = Field(default=0.01, ge=0)


class TFPlant(_Section):
    kind: Literal["tf"]
    num: list[float] = Field(min_length=2)
    den: list[float] = Field(min_length=1)
    noise_variance: float = Field(default=0.0, ge=0)

    @model_validator(mode="after")
    def _proper(self):
        if self.den[0] != 1.0:
            raise MixtuneError(f"den must be monic (den[0] = 1, got {self.den[0]}); divide num and den by it")
        if self.num[0] != 0.0:
            raise MixtuneError("num[0] must be 0 (a delay of at least one sample) for closed-loop runs")
        return self


class GymPlantSection(_Section):
    kind: Literal["gym"]
    id: str
    output: int = Field(default=0, ge=0)


class StudySection(_Section):
    stale_after_hours: float = Field(default=24.0, gt=0)


class SignalsSection(_Section):
    """The rig's operating point and units: asks, tells, the reference and the input limits are in
    the rig's raw units; mixtune works in deviations from ``(u_offset, y_offset)`` inside."""

    u_offset: Signal = 0.0
    y_offset: Signal = 0.0
    #: seconds per sample, for reports
    sample_time: float | None = Field(default=None, gt=0)
    u_unit: str = Field(default="", max_length=20)
    y_unit: str = Field(default="", max_length=20)


class StudyConfig(_Section):
    """A whole study: the task, the budget, the policy and its box, the strategy, the model, the plant."""

    task: Task
    budget: Budget
    policy: PolicySection
    theta: ThetaBox
    strategy: StrategySection = AutoStrategy()
    safety: SafetySection = SafetySection()
    model: ModelSection = ModelSection()
    plant: Annotated[Union[PrototypePlant, TFPlant, GymPlantSection], Field(discriminator="kind")] | None = None
    study: StudySection = StudySection()
    signals: SignalsSection = SignalsSection()
    identification: IdentificationSection = IdentificationSection()

    @field_validator("strategy", mode="before")
    @classmethod
    def _auto_by_default(cls, value):
        if isinstance(value, dict) and "name" not in value:
            return {"name": "auto", **value}
        return value

    @model_validator(mode="before")
    @classmethod
    def _input_std_alias(cls, data, info: ValidationInfo):
        model, ident = (data.get(k) if isinstance(data, dict) else None for k in ("model", "identification"))
        if not (isinstance(model, dict) and isinstance(ident, dict) and model.get("input_std") is not None):
            return data
        if ident.get("input", "gaussian") != "gaussian":
            raise MixtuneError(f"[model] input_std is the gaussian input's amplitude; with [identification] "
                               f"input = {ident['input']!r} give [identification] amplitude instead")
        if "amplitude" in ident and ident["amplitude"] != model["input_std"]:
            raise MixtuneError(f"[model] input_std = {model['input_std']} and [identification] amplitude = "
                               f"{ident['amplitude']} say different things; keep one of them")
        return data

    @model_validator(mode="after")
    def _consistent(self, info: ValidationInfo):
        from ..policies import get_policy

        d = get_policy(POLICY_NAMES[self.policy.name]).n_params
        if len(self.theta.low) != d:
            raise MixtuneError(f"policy {self.policy.name!r} has {d} parameter(s) but [theta] low/high have "
                             f"{len(self.theta.low)}; give one bound per parameter")
        L, n = self.task.L, self.budget.n_tot
        s = self.strategy
        if s.name == "auto" and s.n_identify is not None and s.n_identify > n:
            raise MixtuneError(f"[strategy] n_identify = {s.n_identify} exceeds the budget n_tot = {n}; lower it")
        if s.name == "mixed" and s.n_queries * L > n:
            raise MixtuneError(f"[strategy] n_queries = {s.n_queries} queries of L = {L} exceed the budget n_tot = {n}; "
                               "use fewer queries or raise n_tot")
        if s.name in ("model-free", "bo", "safeopt") and n < L:
            raise MixtuneError(f"budget n_tot = {n} is too small for strategy {s.name!r}: one query takes L = {L} "
                               f"samples; raise n_tot to at least {L}")
        if s.name == "auto" and self.model.grid_points != ModelSection.model_fields["grid_points"].default:
            raise MixtuneError("[model] grid_points applies to the thesis's fixed splits only; strategy 'auto' "
                               "evaluates the model on its own candidates: remove it")
        if self.model.input_limits == "find" and s.name != "auto":
            raise MixtuneError(f'[model] input_limits = "find" applies to strategy \'auto\' only, not {s.name!r}; '
                               "declare the limits as [low, high] or remove the key")
        self._check_signals()
        st = self.safety.safe_theta
        if st is not None and (len(st) != d or any(not lo <= v <= hi for v, lo, hi in zip(st, self.theta.low, self.theta.high))):
            raise MixtuneError(f"[safety] safe_theta = {st} must be a point of the box [theta] (one value per "
                               f"parameter, between low and high)")
        if info.context and info.context.get("stored"):
            return self  # validated in full when the study was created; built when it is used
        built = self.strategy_object(0)  # the split is the built strategy's
        n_mb, k = built.n_planned_identification, built.n_planned_queries
        if s.name in ("model-based", "mixed", "simc") or (s.name == "auto" and n_mb > 0):
            need = self.min_identification_samples()
            if n_mb < need:
                raise MixtuneError(
                    f"budget n_tot = {n} is too small for strategy {s.name!r}"
                    + (f" with {k} queries of L = {L}" if k else "")
                    + f": it leaves {n_mb} identification samples and the model needs at least {need}; "
                    + "raise n_tot, use fewer queries or lower the model orders")
        return self

    def _check_signals(self):
        """The identification input's alias and bounds, the output limits, against the operating point."""
        ident, u0, y0 = self.identification, self.signals.u_offset, self.signals.y_offset
        for key, bound, inside in (("low", ident.low, lambda b: b < u0), ("high", ident.high, lambda b: b > u0)):
            if bound is not None and not inside(bound):
                raise MixtuneError(f"[identification] {key} = {bound} must leave room around the operating point "
                                   f"[signals] u_offset = {u0} (low < u_offset < high)")
        s = self.safety
        for key, bound, inside in (("output_low", s.output_low, lambda b: b < y0),
                                   ("output_high", s.output_high, lambda b: b > y0)):
            if bound is not None and not inside(bound):
                raise MixtuneError(f"[safety] {key} = {bound} must leave the operating point [signals] y_offset = "
                                   f"{y0} inside (the plant at rest would already violate it)")

    def excitation(self):
        """The identification input, in deviations from ``u_offset``."""
        from ..excitation import Excitation

        ident, u0 = self.identification, self.signals.u_offset
        amplitude = ident.amplitude if self.model.input_std is None else self.model.input_std
        return Excitation(ident.input, amplitude, None if ident.low is None else ident.low - u0,
                          None if ident.high is None else ident.high - u0)

    def min_identification_samples(self) -> int:
        m = self.model
        orders = sum(v or 0 for v in (m.na, m.nb, m.nc, m.nd, m.nf, m.n))
        return max(2, orders + m.nk + 1)

    # ------------------------------------------------------------------ builders
    def problem(self):
        """The :class:`~mixtune.strategies.TuningProblem` of this config."""
        from ..costs import ReturnSpec
        from ..policies import get_policy
        from ..problem import TuningProblem
        from ..sysid import make_estimator

        m = self.model
        est_orders = {"fir": ("n", "nk"), "arx": ("na", "nb", "nk"), "armax": ("na", "nb", "nc", "nk"),
                      "oe": ("nb", "nf", "nk"), "bj": ("nb", "nc", "nd", "nf", "nk")}[m.structure]
        orders = {k: getattr(m, k) for k in est_orders if getattr(m, k) is not None}
        kernel = m.kernel if m.structure in ("fir", "arx") else None  # PEM for ARMAX/OE/BJ
        estimator = make_estimator(m.structure, kernel, **orders)
        low, high = np.asarray(self.theta.low), np.asarray(self.theta.high)
        if low.size == 1:
            grid = np.round(np.linspace(low[0], high[0], m.grid_points), 12)
        else:
            from scipy.stats import qmc

            # the first grid_points of a base-2 Sobol sequence (``random(n)`` warns for n not a power of 2)
            base2 = int(np.ceil(np.log2(m.grid_points)))
            grid = low + qmc.Sobol(low.size, seed=0).random_base2(base2)[: m.grid_points] * (high - low)
        return TuningProblem(
            n_total=self.budget.n_tot, spec=ReturnSpec(T=self.task.T, L=self.task.L, u_weight=self.task.u_weight),
            policy=get_policy(POLICY_NAMES[self.policy.name]), bounds=np.column_stack([low, high]),
            grid=grid, n_mc=m.n_mc, estimator=estimator, mb_noise=m.noise,
            reference=self.task.deviation(self.signals.y_offset), excitation=self.excitation(),
            actuator=m.actuator(self.signals.u_offset),
            output_limits=self.safety.output_limits(self.signals.y_offset))

    def strategy_object(self, seed=0):
        """The sequential strategy of this config."""
        return self.strategy.build(self.problem(), self.safety.safety(), seed,
                                   find_limits=self.model.input_limits in (None, "find"))

    def make_plant(self, random_state=None):
        """The simulated plant of ``[plant]`` (for `study simulate` and `mixtune run`)."""
        from ..plants import LTIPlant, make_plant

        p = self.plant
        if p is None:
            raise MixtuneError("the config has no [plant] section; add one (kind = \"prototype\", \"tf\" or \"gym\") "
                               "to simulate the study")
        if p.kind == "prototype":
            return make_plant("prototype", noise_variance=p.noise_variance, random_state=random_state)
        if p.kind == "tf":
            return LTIPlant(p.num, p.den, p.noise_variance, random_state=random_state)
        from ..envs import GymPlant

        seed = None if random_state is None else int(np.random.default_rng(random_state).integers(2**31))
        try:
            return GymPlant(p.id, output=p.output, seed=seed)
        except Exception as exc:  # noqa: BLE001 - gymnasium raises its own error types for unknown ids
            raise MixtuneError(f"[plant] id = {p.id!r}: Gymnasium cannot make it ({exc})") from None


#: discriminator tags in a validation error's location: not keys the user wrote
_TAGS = ("prototype", "tf", "gym", "auto", "mixed", "model-based", "model-free", "bo", "safeopt", "simc", "relay")

#: which strategies take each strategy key
_STRATEGY_KEYS = {}
for _cls in (AutoStrategy, MixedStrategy, PlainStrategy, RelayStrategy):
    for _key in _cls.model_fields:
        _STRATEGY_KEYS.setdefault(_key, []).append(_cls)


def _strategy_error(err) -> str | None:
    """A strategy key the chosen strategy does not take, or a missing one, in the user's terms."""
    loc = err["loc"]
    if err["type"] == "union_tag_invalid" and tuple(loc) == ("strategy",):
        tags = err["ctx"]["expected_tags"]
        return f"[strategy] name: Input should be one of {tags} (got {err['ctx']['tag']!r})"
    if len(loc) != 3 or loc[0] != "strategy":
        return None
    tag, key = loc[1], loc[2]
    if err["type"] == "extra_forbidden" and key in _STRATEGY_KEYS:
        owners = sorted({n for c in _STRATEGY_KEYS[key] for n in c.model_fields["name"].annotation.__args__})
        return (f"[strategy] {key} applies to strategy {' or '.join(repr(o) for o in owners)} only, not {tag!r}; "
                "remove it")
    if err["type"] == "missing" and tag == "mixed" and key == "n_queries":
        return "[strategy] strategy 'mixed' needs n_queries (the number of plant queries, e.g. 2)"
    return None


def upgrade_stored(config: dict) -> dict:
    """A config as stored by an earlier mixtune, in today's form: the strategy section held every
    key with its default (a ``placement`` that was only ever "uniform", the auto-only keys of a
    fixed split); the keys the chosen strategy does not take are dropped when they hold those
    defaults, so that the stored study opens as it ran."""
    config = dict(config)
    s = dict(config.get("strategy") or {})
    defaults = {"placement": "uniform", "n_queries": None, "n_identify": None, "acquisition": "lcb",
                "surrogates": None, "model_check": "outputs", "check_level": 0.05}
    name = s.get("name", "auto")
    takes = next(c for c in (AutoStrategy, MixedStrategy, PlainStrategy, RelayStrategy)
                 if name in c.model_fields["name"].annotation.__args__) if name in _TAGS else AutoStrategy
    for key, default in defaults.items():
        if key in s and key not in takes.model_fields and s[key] == default:
            del s[key]
    config["strategy"] = s
    return config


def _where(loc) -> str:
    # pydantic names a union's members in the location ("function-after[...]", "list[...]"): not keys
    parts = [str(x) for x in loc if not isinstance(x, int) and x not in _TAGS and "[" not in str(x)]
    if not parts:
        return "the config"
    if len(parts) == 1:
        return f"[{parts[0]}]"
    return f"[{parts[0]}] {'.'.join(parts[1:])}"


def parse_config(data: dict, source: str = "the config") -> StudyConfig:
    """Validate a parsed TOML document; one line naming the key at fault on error."""
    try:
        return StudyConfig.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        where, kind = _where(err["loc"]), err["type"]
        special = _strategy_error(err)
        if special is not None:
            msg = special
        elif kind == "missing":
            msg = f"{where} is missing; add it (see `mixtune study template`)"
        elif kind == "extra_forbidden":
            msg = f"{where} is not a known key; remove it or check its spelling (see `mixtune study template`)"
        else:
            text = err["msg"].removeprefix("Value error, ")
            got = err.get("input")
            shown = "" if isinstance(got, dict) or got is None else f" (got {got!r})"
            msg = f"{text}{shown}" if where == "the config" else f"{where}: {text}{shown}"
        more = len({_where(e["loc"]) for e in exc.errors()}) - 1  # a union's members fail at the same key
        raise MixtuneError(f"{source}: {msg}" + (f" (and {more} more problem(s))" if more else "")) from None


def load_config(path) -> StudyConfig:
    """Read and validate a TOML study config."""
    p = Path(path)
    if not p.is_file():
        raise MixtuneError(f"config file {p} does not exist" + (" (it is a folder)" if p.is_dir() else "")
                           + "; write one with `mixtune study template > study.toml`")
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8-sig"))
    except tomllib.TOMLDecodeError as exc:
        raise MixtuneError(f"{p} is not valid TOML: {exc}") from None
    except UnicodeDecodeError:
        raise MixtuneError(f"{p} is not UTF-8 text; save it as UTF-8") from None
    return parse_config(data, str(p))


TEMPLATE = '''\
# mixtune study configuration. Create a study with
#   mixtune study create study.db --config study.toml

[task]                 # the return (5.35) of one closed-loop query
T = 10                 # window length: each window of T samples is one trajectory
L = 50                 # samples of one query (the policy runs L steps from rest)
reference = 1.0        # step reference r_t, or a list of L numbers (a profile)
u_weight = 0.0         # stage cost (y_t - r_t)^2 + u_weight (u_t - u_offset)^2

[budget]
n_tot = 200            # plant samples in all: identification N_mb + queries k * L <= n_tot

[policy]
name = "thesis-integrator"   # u_t = theta (u_{t-1} + r_t - y_t); also "integrator", "p", "pi", "pid"

[theta]                # the box Theta, one entry per policy parameter
low = [0.0]
high = [0.5]

[strategy]
name = "auto"          # "auto" (default): identify, then safe sequential queries, a fusion that
                       # learns how far to trust the model; the thesis's fixed splits: "model-based",
                       # "mixed" (with n_queries = k: identify with n_tot - k L, then k uniform
                       # queries), "model-free"; "bo": Bayesian optimisation on the plant alone;
                       # "safeopt": safe BO on the plant alone, from [safety] safe_theta and the
                       # cost limit (limit, or limit_factor x the plant's cost at safe_theta);
                       # "simc": the SIMC PI rule on the model identified with all of n_tot;
                       # "relay": a relay experiment (amplitude, hysteresis), the Ziegler-Nichols
                       # PI of its limit cycle, one query of it
# n_identify = 50      # auto: identification samples (default: a quarter of n_tot, rounded up to L)
# acquisition = "lcb"  # auto: "lcb" (lower confidence bound), "logei", "model-density" (the
                       # thesis's proposal: theta drawn inversely to the model-based cost), or
                       # "kg" (the knowledge gradient: where an answer lowers theta*'s cost most)
# model_check = "outputs"  # auto: the queries judge the model by their outputs and costs
                       # ("outputs"), or by their costs alone ("costs"); a rejected model
                       # sends the rest of the budget to queries and is not taken for plant data
# check_level = 0.05   # auto: the level at which the queries reject the model
# trust = "checks"     # auto: a rejected model keeps its whole veto over the safe set ("checks"),
                       # or its veto is weighed by the evidence against it, and the safe set grows
                       # from the plant's own answers ("weighed"); "guarded": the same for the
                       # sampled models, while the guard (the model's shape fitted to the queries)
                       # loses its veto only as the plant GP predicts the queries better than it
# confirm = "queries"  # auto: the rest of the budget identifies when no query rejects the model
                       # ("queries"), or only when one of them could have: where the sampled
                       # models differ, not at the open loop ("tested")
# reference_model = true  # auto: a model that misses its own data is replaced by a flexible one
                          # (ARX(10,10) TC, delay 1) fitted to the same records, when that one
                          # reproduces them; false: keep the [model] as declared
# gain_correction = true   # auto: once the queries' gain check finds the plant's gain off the
                           # model's, fit the surrogates to the sampled models at the measured
                           # gain (safety judged at the worse of both gains)
# noise_correction = false  # auto, true: once the queries' outputs are quieter than the model's
                            # noise says (a nonlinearity its identification took for noise), run
                            # the models with the noise the queries show, and go on querying
# pool_queries = false  # auto, true: once the queries confirm the model, identify it again from
                        # their closed-loop records as well as the identification records
# reference_veto = true  # auto: a model that misses its own data keeps no theta in the safe set
                         # where a flexible model fitted to the same records sees the loop's
                         # return over the cost limit
# amplitude = 1.0      # relay: its amplitude around u_offset (default [identification] amplitude)
# hysteresis = 0.0     # relay: its hysteresis (output units; above the output noise, or it chatters)

[safety]               # auto, safeopt: a query is only asked inside the safe set
# safe_theta = [0.0]   # a theta known to be safe (default: the low corner of [theta]; 0 = open loop)
limit_factor = 2.0     # cost limit = limit_factor x the model's cost at safe_theta ...
# limit = 20.0         # ... or an absolute cost limit
alpha = 0.05           # at most this fraction of sampled models may exceed the limit at a query
                       # (each at its worst with its gain off by the share m of the output that
                       # the model misses on its own data: x (1 - m), x (1 + m))
beta = 2.0             # and the predicted plant cost + beta sd (log scale) must stay below it
# output_low = -1.0    # the output's limits (raw units): at most alpha of the sampled models may
# output_high = 2.0    # leave them during a query; told queries report whether the plant did

[identification]       # the input of the identification experiment
input = "gaussian"     # white noise; "prbs" (a maximum-length binary sequence); "multisine"
amplitude = 1.0        # its standard deviation, the PRBS level, the multisine peak
# low = -4.0           # bounds (raw units) the asked input never leaves
# high = 6.0

[model]                # the model identified from the white-noise experiment
structure = "arx"      # as `mixtune identify`: fir, arx, armax, oe, bj
kernel = "tc"          # kernel-based PEM (fir/arx): tc, dc, di, ss, or none (least squares)
na = 10
nb = 10
nk = 1
n_mc = 1000            # sampled models for the model-based cost
# grid_points = 6      # the fixed splits' model-based points in Theta (auto uses its own candidates)
# input_std = 1.0      # the same as [identification] amplitude with input = "gaussian"
# input_limits = [-0.3, 0.3]  # the actuator's limits, if the plant clips its input: the model is
                       # identified from the clipped input and simulated behind the same clip;
                       # "find" (auto's default): limits, a dead zone or a cubic searched for
                       # by the evidence; "none": the input is linear, do not search

[plant]                # only for `mixtune study simulate` and `mixtune run`
kind = "prototype"     # plant (5.37); or "tf" with num, den (z^-k) and noise_variance; or "gym" with id

[signals]              # the rig's operating point: asks, tells, [task] reference and [model]
u_offset = 0.0         # input_limits are in raw units (volts, metres); mixtune works in deviations
y_offset = 0.0         # from (u_offset, y_offset) inside
# sample_time = 1.0    # seconds per sample, for reports
# u_unit = "V"
# y_unit = "m"

[study]
stale_after_hours = 24.0   # a pending experiment older than this is listed as stale
'''
