"""Plants and the budgeted plant oracle.

Every plant implements one protocol, :class:`Plant`: an open-loop
identification experiment ``identify(u) -> y`` and a closed-loop run
``run(policy, theta, L, reference) -> Trajectory`` of ``L`` samples from rest.
:class:`LTIPlant` simulates a transfer function, :class:`CallablePlant` drives a
user's sampler ``step(u_t) -> y_{t+1}`` (an instrument driver, a simulator),
:class:`mixtune.envs.GymPlant` a Gymnasium environment, and :class:`ManualPlant`
asks a person (or a function) for each record. :class:`BudgetedPlant` wraps any
of them, charges every sample against ``N_tot`` and records every interaction;
a request is validated, then charged, then run, so a refused request costs nothing.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Protocol, runtime_checkable

import numpy as np

from ._validation import check_positive, check_random_state, check_signal
from .closed_loop import Trajectory, expected_stage_costs, reference_signal, simulate
from .costs import ReturnSpec
from .errors import BudgetExceededError, MixtuneError
from .policies import Policy
from .sysid import PolynomialModel, from_transfer_function

__all__ = [
    "Plant",
    "LTIPlant",
    "Saturation", "DeadZone", "Cubic",
    "HammersteinPlant",
    "DriftingPlant",
    "ColouredNoisePlant",
    "SteppedPlant",
    "CallablePlant",
    "ManualPlant",
    "BudgetedPlant",
    "BudgetExceededError",
    "Interaction",
    "PLANTS",
    "make_plant",
    "PROTOTYPE_A",
    "PROTOTYPE_B",
]

#: Plant (5.37) of the prototypical example, coefficients of ``z^-k``.
PROTOTYPE_B = (0.0, 0.0, 0.0, 0.28261, 0.50666)
PROTOTYPE_A = (1.0, -1.41833, 1.58939, -1.31608, 0.88642)


@runtime_checkable
class Plant(Protocol):
    """What mixtune needs of a plant.

    ``identify(u)`` runs an open-loop experiment from rest and returns the
    measured output ``y`` (1-D, ``len(u)`` samples, ``y_t`` measured before
    ``u_t`` is applied). ``run(policy, theta, L, reference)`` runs the policy with
    one ``theta`` for ``L`` samples from rest and returns a :class:`Trajectory`
    of 1-D signals of length ``L``.
    """

    def identify(self, u) -> np.ndarray: ...

    def run(self, policy: Policy, theta, L: int, reference=1.0) -> Trajectory: ...


def _one_theta(policy: Policy, theta) -> np.ndarray:
    theta = policy.check_theta(theta)
    if theta.shape[0] != 1:
        raise MixtuneError(
            f"a plant run takes one theta, got {theta.shape[0]} of dimension {theta.shape[1]}; run them one at a time"
        )
    return theta


class LTIPlant:
    """A simulated SISO discrete-time LTI plant ``y = B/A u + e``, ``e ~ N(0, noise_variance)``.

    Parameters
    ----------
    num, den : array_like
        Numerator ``B`` and monic denominator ``A`` in ``z^-1`` (the order of
        :class:`control.TransferFunction` and :func:`mixtune.closed_loop.simulate`);
        ``b_0 = 0`` for closed-loop use.
    noise_variance : float
        Variance of the white output noise (the controller sees the noisy output).
    random_state : int, Generator or None
        Seed of the output noise.
    """

    def __init__(self, num, den, noise_variance: float = 0.0, random_state=None):
        self.num = np.asarray(num, dtype=float)
        self.den = np.asarray(den, dtype=float)
        self.noise_variance = noise_variance
        self.random_state = random_state
        self._rng = check_random_state(random_state)

    @classmethod
    def from_transfer_function(cls, sys, noise_variance: float = 0.0, random_state=None) -> "LTIPlant":
        """Build the plant from a discrete-time :class:`control.TransferFunction`."""
        m = from_transfer_function(sys)
        return cls(m.b, m.a, noise_variance, random_state)

    @property
    def model(self) -> PolynomialModel:
        return PolynomialModel(a=self.den, b=self.num, noise_variance=self.noise_variance)

    def _noise(self, shape) -> np.ndarray:
        if self.noise_variance == 0:
            return np.zeros(shape)
        return np.sqrt(self.noise_variance) * self._rng.standard_normal(shape)

    #: static input nonlinearity the plant applies to ``u`` (``None``: linear); see HammersteinPlant
    actuator = None

    def identify(self, u) -> np.ndarray:
        """Open-loop run from rest: returns the measured output for input ``u``."""
        u = check_signal(u, "u")
        return self.model.simulate(u if self.actuator is None else self.actuator(u)) + self._noise(u.shape)

    def run(self, policy: Policy, theta, L: int, reference=1.0) -> Trajectory:
        """Closed-loop run of ``L`` steps from rest with one ``theta`` (noisy measured output)."""
        theta = _one_theta(policy, theta)
        r = reference_signal(reference, L)
        traj = simulate(self.num, self.den, policy, theta, L, r, noise=self._noise((1, L)), actuator=self.actuator)
        return Trajectory(y=traj.y[0], u=traj.u[0], x=traj.x[0], r=traj.r)

    def expected_return(self, policy: Policy, theta, spec: ReturnSpec, reference=1.0) -> np.ndarray:
        """Exact expected window-averaged return of each theta (expectation over the noise)."""
        if not spec.quadratic:
            raise MixtuneError("the exact expected cost is available for the quadratic cost (y - r)^2 + u_weight u^2 "
                               "only")
        c = expected_stage_costs(self.num, self.den, policy, theta, spec.L, self.noise_variance, reference,
                                 spec.u_weight, self._noise_impulse(spec.L))
        return spec.returns(c)

    def _noise_impulse(self, L: int):
        """The output noise's response to a unit white impulse (``None``: the noise is white)."""
        return None

    def __repr__(self) -> str:
        return f"LTIPlant(num={self.num.tolist()}, den={self.den.tolist()}, noise_variance={self.noise_variance})"


@dataclass(frozen=True)
class Saturation:
    """Actuator limits: the plant receives ``clip(u, low, high)`` (picklable, unlike a lambda).

    One side may be open (``low = -inf`` or ``high = inf``), e.g. a heater that cannot cool."""

    low: float = -1.0
    high: float = 1.0

    def __post_init__(self):
        if not (self.low < self.high and self.low < np.inf and self.high > -np.inf):
            raise MixtuneError(f"actuator limits ({self.low}, {self.high}) must have low < high "
                               "(one side may be infinite: open)")

    def __call__(self, u):
        return np.clip(u, self.low, self.high)


@dataclass(frozen=True)
class DeadZone:
    """An actuator that does nothing below ``width`` in magnitude: ``sign(u) max(|u| - width, 0)``."""

    width: float = 0.1

    def __call__(self, u):
        u = np.asarray(u, dtype=float)
        return np.sign(u) * np.maximum(np.abs(u) - self.width, 0.0)

    def to_dict(self) -> dict:
        return {"kind": "dead-zone", "width": float(self.width)}


@dataclass(frozen=True)
class Cubic:
    """An actuator whose gain grows with the input: ``u + a u^3``."""

    a: float = 0.5

    def __call__(self, u):
        u = np.asarray(u, dtype=float)
        return u + self.a * u**3

    def to_dict(self) -> dict:
        return {"kind": "cubic", "a": float(self.a)}


class HammersteinPlant(LTIPlant):
    """An LTI plant behind a static input nonlinearity: ``y = B/A f(u) + e``.

    ``f`` (``actuator``, e.g. :class:`Saturation`) acts in identification and in
    closed loop; the policy's own ``u_t`` is not clipped (no anti-windup). Its
    expected cost has no closed form: :meth:`monte_carlo_return` estimates it.
    """

    def __init__(self, num, den, actuator=Saturation(), noise_variance: float = 0.0, random_state=None):
        super().__init__(num, den, noise_variance, random_state)
        if not callable(actuator):
            raise MixtuneError(f"actuator={actuator!r} must be callable, e.g. Saturation(-0.3, 0.3)")
        self.actuator = actuator

    def expected_return(self, policy, theta, spec, reference=1.0):
        raise MixtuneError("a plant with a nonlinear actuator has no closed-form expected cost; "
                           "use monte_carlo_return(policy, theta, spec, n_runs, seed)")

    def monte_carlo_return(self, policy: Policy, theta, spec: ReturnSpec, n_runs: int = 2000, seed=0,
                           reference=1.0, chunk: int = 250) -> tuple[np.ndarray, np.ndarray]:
        """Mean return of each theta over ``n_runs`` noisy runs and its standard error.

        Common random numbers: every theta sees the same ``n_runs`` noise
        sequences, so differences between thetas are estimated far more
        precisely than each value.
        """
        theta = policy.check_theta(theta)
        rng = check_random_state(seed)
        sd = np.sqrt(self.noise_variance)
        rets = []
        for start in range(0, int(n_runs), chunk):
            n = min(chunk, int(n_runs) - start)
            e = sd * rng.standard_normal((n, 1, spec.L))
            tr = simulate(self.num, self.den, policy, theta, spec.L, reference, noise=e, actuator=self.actuator)
            with np.errstate(over="ignore", invalid="ignore"):
                rets.append(spec.returns(spec.stage_costs(tr.y, tr.u, tr.r)))
        r = np.concatenate(rets, axis=0)
        return r.mean(axis=0), r.std(axis=0, ddof=1) / np.sqrt(r.shape[0])

    def __repr__(self) -> str:
        return (f"HammersteinPlant(num={self.num.tolist()}, den={self.den.tolist()}, actuator={self.actuator!r}, "
                f"noise_variance={self.noise_variance})")


class DriftingPlant(LTIPlant):
    """A plant whose gain drifts between identification and the closed-loop queries.

    Identification sees ``B/A``; every later run (and :meth:`expected_return`)
    sees ``gain * B/A``, e.g. an actuator that warms up or a load that changes.
    """

    def __init__(self, num, den, gain: float = 1.3, noise_variance: float = 0.0, random_state=None):
        super().__init__(num, den, noise_variance, random_state)
        self.gain = check_positive(gain, "gain")
        self._nominal = PolynomialModel(a=self.den, b=self.num, noise_variance=noise_variance)
        self.num = self.gain * self.num

    def identify(self, u) -> np.ndarray:
        u = check_signal(u, "u")
        return self._nominal.simulate(u) + self._noise(u.shape)

    def __repr__(self) -> str:
        return (f"DriftingPlant(num={(self.num / self.gain).tolist()}, den={self.den.tolist()}, gain={self.gain}, "
                f"noise_variance={self.noise_variance})")


class ColouredNoisePlant(LTIPlant):
    """An LTI plant with coloured output noise: ``y = B/A u + e``, ``e_t = a e_(t-1) + sqrt(1 - a^2) w_t``.

    ``w`` is white of variance ``noise_variance``, and every run starts with ``e_(-1) = 0``, so the
    noise's variance rises to ``noise_variance`` within a few ``1 / (1 - a)`` samples; a model that
    takes the noise for white (or for ARX's ``1/A``) is wrong about it. The loop is still linear:
    :meth:`expected_return` is exact (the response to a unit ``w`` impulse is the response to the
    filter's impulse response).
    """

    def __init__(self, num, den, pole: float = 0.9, noise_variance: float = 0.0, random_state=None):
        super().__init__(num, den, noise_variance, random_state)
        if not 0 <= pole < 1:
            raise MixtuneError(f"pole={pole} must lie in [0, 1) (the noise filter's pole)")
        self.pole = float(pole)

    def _filter(self, w) -> np.ndarray:
        from scipy.signal import lfilter

        return lfilter([np.sqrt(1.0 - self.pole**2)], [1.0, -self.pole], w, axis=-1)

    def _noise(self, shape) -> np.ndarray:
        return self._filter(super()._noise(shape))

    def _noise_impulse(self, L: int):
        imp = np.zeros(L)
        imp[0] = 1.0
        return self._filter(imp)

    def __repr__(self) -> str:
        return (f"ColouredNoisePlant(num={self.num.tolist()}, den={self.den.tolist()}, pole={self.pole}, "
                f"noise_variance={self.noise_variance})")


class SteppedPlant:
    """A plant driven one sample at a time: subclasses give ``reset() -> y_0`` and
    ``step(u_t) -> y_{t+1}``; identification and closed-loop runs are built on them.

    ``step`` may return ``None`` to say the run ended early (a fall, a trip of a
    safety switch); the rest of the run then holds the last output and input,
    and :attr:`Trajectory.terminated` is set.
    """

    def reset(self) -> float:  # pragma: no cover - abstract
        raise NotImplementedError

    def step(self, u: float):  # pragma: no cover - abstract
        raise NotImplementedError

    def _measure(self, value) -> float:
        y = float(np.asarray(value, dtype=float).reshape(-1)[0])
        if not np.isfinite(y):
            raise MixtuneError(f"{type(self).__name__} returned a non-finite output {y}; check the plant or its sensor")
        return y

    def identify(self, u) -> np.ndarray:
        u = check_signal(u, "u")
        y = np.empty(u.size)
        y[0] = self._measure(self.reset())
        for t in range(1, u.size):
            nxt = self.step(float(u[t - 1]))
            if nxt is None:
                y[t:] = y[t - 1]
                break
            y[t] = self._measure(nxt)
        return y

    def run(self, policy: Policy, theta, L: int, reference=1.0) -> Trajectory:
        theta = _one_theta(policy, theta)
        L = int(L)
        r = reference_signal(reference, L)
        y, u = np.zeros(L), np.zeros(L)
        state = policy.initial_state((1,))
        yt, terminated = self._measure(self.reset()), False
        for t in range(L):
            y[t] = yt
            if terminated:
                u[t] = u[t - 1]
                continue
            ut, state = policy.step(theta, np.array([yt]), r[t], state)
            u[t] = float(ut[0])
            if t < L - 1:
                nxt = self.step(u[t])
                terminated = nxt is None
                yt = yt if terminated else self._measure(nxt)
        return Trajectory(y=y, u=u, x=y.copy(), r=r, terminated=terminated)


class CallablePlant(SteppedPlant):
    """A user's sampler as a plant: ``step(u_t) -> y_{t+1}`` and ``reset() -> y_0``.

    Examples
    --------
    >>> state = {"x": 0.0}
    >>> def reset():
    ...     state["x"] = 0.0
    ...     return 0.0
    >>> def step(u):                      # y_{t+1} = 0.5 y_t + u_t
    ...     state["x"] = 0.5 * state["x"] + u
    ...     return state["x"]
    >>> CallablePlant(step, reset).identify([1.0, 0.0, 0.0]).tolist()
    [0.0, 1.0, 0.5]
    """

    def __init__(self, step: Callable, reset: Callable | None = None):
        if not callable(step) or (reset is not None and not callable(reset)):
            raise TypeError("CallablePlant needs callables step(u) -> y and reset() -> y0")
        self._step, self._reset = step, reset

    def reset(self) -> float:
        return 0.0 if self._reset is None else self._reset()

    def step(self, u: float):
        return self._step(u)


class ManualPlant:
    """A plant whose records come from outside: a person in the lab, a data logger.

    ``answer(request) -> (u, y)`` is called with a dict describing the
    experiment (``kind``, ``n_samples``, ``u`` or ``theta`` and ``reference``) and
    returns the applied input and the measured output. The default asks on the
    terminal for the path of a CSV file with columns ``u, y``.
    """

    def __init__(self, answer: Callable | None = None):
        self.answer = answer

    def _ask(self, request: dict):
        if self.answer is not None:
            return self.answer(request)
        from .sysid import read_io_csv

        shown = {k: (np.round(v, 6).tolist() if isinstance(v, np.ndarray) else v) for k, v in request.items()}
        path = input(f"run this experiment on the plant, then give the CSV (u,y) path:\n{shown}\n> ")
        return read_io_csv(path.strip())

    def _checked(self, request, n):
        u, y = self._ask(request)
        u, y = check_signal(u, "u"), check_signal(y, "y")
        if u.size != n or y.size != n:
            raise MixtuneError(f"the record has {u.size} inputs and {y.size} outputs; the experiment asked for {n} of each")
        return u, y

    def identify(self, u) -> np.ndarray:
        u = check_signal(u, "u")
        got, y = self._checked({"kind": "identify", "n_samples": u.size, "u": u}, u.size)
        if not np.allclose(got, u, rtol=1e-6, atol=1e-9):
            raise MixtuneError("the recorded input differs from the identification input that was asked; apply that input")
        return y

    def run(self, policy: Policy, theta, L: int, reference=1.0) -> Trajectory:
        theta = _one_theta(policy, theta)
        r = reference_signal(reference, L)
        u, y = self._checked({"kind": "query", "n_samples": int(L), "theta": theta[0], "reference": r}, int(L))
        return Trajectory(y=y, u=u, x=y.copy(), r=r)


@dataclass(frozen=True)
class Interaction:
    """One recorded interaction with the plant."""

    kind: str  # "identification" or "query"
    u: np.ndarray
    y: np.ndarray
    theta: np.ndarray | None = None
    cost: np.ndarray | None = None  # stage costs of a query
    samples: int = 0


class BudgetedPlant:
    """Any :class:`Plant` behind an oracle that charges every sample against ``n_total``.

    The ledger is append-only: ``used`` is the sum of the recorded
    interactions and cannot be set. A request is validated before it is
    charged and charged before the plant is touched.

    Examples
    --------
    >>> from mixtune.policies import ThesisIntegrator
    >>> oracle = BudgetedPlant(make_plant("prototype", random_state=0), n_total=100)
    >>> _ = oracle.identify(np.zeros(60))
    >>> oracle.remaining
    40
    >>> oracle.query(ThesisIntegrator(), 0.1, ReturnSpec(L=50))
    Traceback (most recent call last):
    ...
    mixtune.errors.BudgetExceededError: a query of 50 samples exceeds the budget: 60 of 100 samples are spent, 40 remain; raise the budget (n_tot) or plan fewer/shorter experiments
    """

    def __init__(self, plant: Plant, n_total):
        try:
            n = float(n_total)
        except (TypeError, ValueError):
            raise MixtuneError(f"the budget n_tot={n_total!r} must be a whole number of plant samples") from None
        if not np.isfinite(n) or n < 0 or n != int(n):
            raise MixtuneError(f"the budget n_tot={n_total!r} must be a non-negative whole number of plant samples")
        if not isinstance(plant, Plant):
            raise TypeError(f"{type(plant).__name__} is not a Plant: it needs identify(u) and run(policy, theta, L, reference)")
        self.plant = plant
        self.n_total = int(n)
        self._records: list[Interaction] = []

    @property
    def records(self) -> tuple[Interaction, ...]:
        return tuple(self._records)

    @property
    def used(self) -> int:
        return sum(r.samples for r in self._records)

    @property
    def remaining(self) -> int:
        return self.n_total - self.used

    def _check_affordable(self, n: int, what: str):
        if n > self.remaining:
            raise BudgetExceededError(
                f"{what} of {n} samples exceeds the budget: {self.used} of {self.n_total} samples are "
                f"spent, {self.remaining} remain; raise the budget (n_tot) or plan fewer/shorter experiments"
            )

    def identify(self, u) -> np.ndarray:
        """Run an identification experiment (costs ``len(u)``); returns the measured output."""
        u = check_signal(u, "u")
        self._check_affordable(u.size, "an identification experiment")
        y = np.asarray(self.plant.identify(u), dtype=float)
        self._records.append(Interaction("identification", u.copy(), y.copy(), samples=u.size))
        return y

    def run(self, policy: Policy, theta, L: int, reference=1.0, spec: ReturnSpec | None = None) -> Trajectory:
        """Run the policy for ``L`` steps (costs ``L``); returns the trajectory."""
        theta = _one_theta(policy, theta)
        L = int(L)
        r = reference_signal(reference, L)
        self._check_affordable(L, "a query")
        traj = self.plant.run(policy, theta, L, r)
        costs = None if spec is None else spec.stage_costs(traj.y, traj.u, traj.r)
        self._records.append(Interaction("query", traj.u.copy(), traj.y.copy(), theta[0].copy(), costs, L))
        return traj

    def query(self, policy: Policy, theta, spec: ReturnSpec, reference=1.0) -> np.ndarray:
        """Run the policy for ``spec.L`` steps (costs ``L``); returns the stage costs."""
        self.run(policy, theta, spec.L, reference, spec=spec)
        return self._records[-1].cost


def _prototype(noise_variance=0.01, random_state=None):
    return LTIPlant(PROTOTYPE_B, PROTOTYPE_A, noise_variance, random_state)


#: Registry of built-in plants: name -> factory(noise_variance=..., random_state=...).
PLANTS = {"prototype": _prototype}


def make_plant(name: str, **kwargs) -> LTIPlant:
    """Build a registered plant (``'prototype'`` is plant (5.37) with ``sigma2 = 0.01``)."""
    if name not in PLANTS:
        raise MixtuneError(f"unknown plant {name!r}; registered plants: {', '.join(PLANTS)}")
    unknown = sorted(set(kwargs) - {"noise_variance", "random_state"})
    if unknown:
        raise MixtuneError(f"plant {name!r} takes noise_variance and random_state, not {', '.join(unknown)}")
    if "noise_variance" in kwargs and kwargs["noise_variance"] is not None:
        if float(kwargs["noise_variance"]) != 0:
            check_positive(kwargs["noise_variance"], "noise_variance")
    return PLANTS[name](**kwargs)
