"""Plants and the budgeted plant oracle.

A plant answers two kinds of request: an open-loop identification experiment
(an input sequence in, the measured output back) and a closed-loop policy query
(a ``theta`` in, ``L`` samples of the loop back). :class:`BudgetedPlant` charges
every sample against ``N_tot`` and records every interaction; a request that
would overspend is refused before the plant is touched.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ._validation import check_positive, check_random_state, check_signal
from .closed_loop import Trajectory, expected_stage_costs, simulate
from .costs import ReturnSpec
from .policies import Policy
from .sysid import PolynomialModel, from_transfer_function

__all__ = [
    "LTIPlant",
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


class BudgetExceededError(ValueError):
    """A request would spend more plant samples than the budget has left."""


class LTIPlant:
    """A simulated SISO discrete-time LTI plant ``y = B/A u + e``, ``e ~ N(0, noise_variance)``.

    Parameters
    ----------
    a, b : array_like
        Denominator (monic) and numerator in ``z^-1``; ``b_0 = 0`` for closed-loop use.
    noise_variance : float
        Variance of the white output noise (the controller sees the noisy output).
    random_state : int, Generator or None
        Seed of the output noise.
    """

    def __init__(self, a, b, noise_variance: float = 0.0, random_state=None):
        self.a = np.asarray(a, dtype=float)
        self.b = np.asarray(b, dtype=float)
        self.noise_variance = noise_variance
        self.random_state = random_state
        self._rng = check_random_state(random_state)

    @classmethod
    def from_transfer_function(cls, sys, noise_variance: float = 0.0, random_state=None) -> "LTIPlant":
        """Build the plant from a discrete-time :class:`control.TransferFunction`."""
        m = from_transfer_function(sys)
        return cls(m.a, m.b, noise_variance, random_state)

    @property
    def model(self) -> PolynomialModel:
        return PolynomialModel(a=self.a, b=self.b, noise_variance=self.noise_variance)

    def _noise(self, shape) -> np.ndarray:
        if self.noise_variance == 0:
            return np.zeros(shape)
        return np.sqrt(self.noise_variance) * self._rng.standard_normal(shape)

    def experiment(self, u) -> np.ndarray:
        """Open-loop run from rest: returns the measured output for input ``u``."""
        u = check_signal(u, "u")
        return self.model.simulate(u) + self._noise(u.shape)

    def run_policy(self, policy: Policy, theta, L: int, reference=1.0) -> Trajectory:
        """Closed-loop run of ``L`` steps from rest with one ``theta`` (noisy measured output)."""
        theta = policy.check_theta(theta)
        if theta.shape[0] != 1:
            raise ValueError("a plant query runs one theta at a time")
        traj = simulate(self.b, self.a, policy, theta, L, reference, noise=self._noise((1, L)))
        return Trajectory(y=traj.y[0], u=traj.u[0], x=traj.x[0], r=traj.r)

    def expected_return(self, policy: Policy, theta, spec: ReturnSpec, reference=1.0) -> np.ndarray:
        """Exact expected window-averaged return of each theta (expectation over the noise)."""
        if spec.cost.__name__ != "quadratic_cost":
            raise ValueError("the exact expected cost is available for the quadratic cost (y - r)^2 only")
        c = expected_stage_costs(self.b, self.a, policy, theta, spec.L, self.noise_variance, reference)
        return spec.returns(c)

    def __repr__(self) -> str:
        return f"LTIPlant(a={self.a.tolist()}, b={self.b.tolist()}, noise_variance={self.noise_variance})"


@dataclass
class Interaction:
    """One recorded interaction with the plant."""

    kind: str  # "identification" or "query"
    u: np.ndarray
    y: np.ndarray
    theta: np.ndarray | None = None
    cost: np.ndarray | None = None  # stage costs of a query
    samples: int = 0


@dataclass
class BudgetedPlant:
    """A plant behind an oracle that charges every sample against ``n_total``.

    Examples
    --------
    >>> from mixtune.policies import SeedIntegrator
    >>> oracle = BudgetedPlant(make_plant("prototype", random_state=0), n_total=100)
    >>> _ = oracle.identify(np.zeros(60))
    >>> oracle.remaining
    40
    >>> oracle.query(SeedIntegrator(), 0.1, ReturnSpec(L=50))
    Traceback (most recent call last):
    ...
    mixtune.plants.BudgetExceededError: a query of 50 samples exceeds the budget: 60 of 100 samples are spent, 40 remain; raise n_total or plan fewer/shorter experiments
    """

    plant: LTIPlant
    n_total: int
    records: list = field(default_factory=list)
    used: int = 0

    def __post_init__(self):
        if int(self.n_total) != self.n_total or self.n_total < 0:
            raise ValueError(f"n_total={self.n_total} must be a non-negative integer number of samples")

    @property
    def remaining(self) -> int:
        return int(self.n_total - self.used)

    def _charge(self, n: int, what: str):
        if n > self.remaining:
            raise BudgetExceededError(
                f"{what} of {n} samples exceeds the budget: {self.used} of {self.n_total} samples are "
                f"spent, {self.remaining} remain; raise n_total or plan fewer/shorter experiments"
            )
        self.used += n

    def identify(self, u) -> np.ndarray:
        """Run an identification experiment (costs ``len(u)``); returns the measured output."""
        u = check_signal(u, "u")
        self._charge(u.size, "an identification experiment")
        y = self.plant.experiment(u)
        self.records.append(Interaction("identification", u.copy(), y.copy(), samples=u.size))
        return y

    def query(self, policy: Policy, theta, spec: ReturnSpec, reference=1.0) -> np.ndarray:
        """Run the policy for ``spec.L`` steps (costs ``L``); returns the stage costs."""
        theta = policy.check_theta(theta)
        self._charge(spec.L, "a query")
        traj = self.plant.run_policy(policy, theta, spec.L, reference)
        costs = spec.stage_costs(traj.y, traj.u, traj.r)
        self.records.append(Interaction("query", traj.u.copy(), traj.y.copy(), theta[0].copy(), costs.copy(), spec.L))
        return costs


def _prototype(noise_variance=0.01, random_state=None):
    return LTIPlant(PROTOTYPE_A, PROTOTYPE_B, noise_variance, random_state)


#: Registry of built-in plants: name -> factory(noise_variance=..., random_state=...).
PLANTS = {"prototype": _prototype}


def make_plant(name: str, **kwargs) -> LTIPlant:
    """Build a registered plant (``'prototype'`` is plant (5.37) with ``sigma2 = 0.01``)."""
    if name not in PLANTS:
        raise ValueError(f"unknown plant {name!r}; registered plants: {', '.join(PLANTS)}")
    if "noise_variance" in kwargs and kwargs["noise_variance"] is not None:
        if float(kwargs["noise_variance"]) != 0:
            check_positive(kwargs["noise_variance"], "noise_variance")
    return PLANTS[name](**kwargs)
