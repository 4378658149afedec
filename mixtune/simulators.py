"""A simulator the user already has, as the model-based source.

Instead of posterior samples of an identified model, the model-based cost curve
can come from a simulator: a :mod:`control` system, a Gymnasium environment with
its own parameters, or a Python callable, each optionally with parameter
uncertainty to sample from. Every simulator gives, for ``M`` sampled variants and
``K`` thetas, the ``L``-step returns (``M x K``), and the curve enters the fusion
exactly like the identified model's (:class:`~mixtune.estimate.ModelBasedCost`).

A simulator is called with a ``seed``; the same seed gives the same sampled
variants, initial states and noise (common random numbers), so returns at new
thetas, asked later (a refined query, ``theta*``), come from the same variants.
"""

from __future__ import annotations

from typing import Callable, Protocol, runtime_checkable

import numpy as np

from .costs import ReturnSpec
from .errors import MixtuneError
from .estimate import ModelBasedCost, model_based_cost
from .policies import Policy
from .sysid import from_transfer_function
from .sysid._polynomial import batched_is_stable

__all__ = ["Simulator", "LTISimulator", "CallableSimulator", "GymSimulator", "simulator_cost"]


@runtime_checkable
class Simulator(Protocol):
    """What mixtune needs of a simulator.

    ``returns(policy, theta, spec, reference, n_samples, seed)`` gives the
    ``n_samples x K`` returns of ``n_samples`` sampled variants at the ``K``
    thetas, and the closed-loop stability of each (``None`` where unknown).
    """

    def returns(self, policy: Policy, theta: np.ndarray, spec: ReturnSpec, reference: np.ndarray, n_samples: int,
                seed: int) -> tuple[np.ndarray, np.ndarray | None]: ...


def _variant_rngs(seed: int, n: int) -> list[np.random.Generator]:
    return [np.random.default_rng(s) for s in np.random.SeedSequence(int(seed)).spawn(int(n))]


def simulator_cost(sim: Simulator, policy: Policy, theta, spec: ReturnSpec, reference, n_samples: int,
                   seed: int) -> ModelBasedCost:
    """The model-based cost curve of a simulator at ``theta`` (``K x d``)."""
    theta = policy.check_theta(theta)
    if not isinstance(sim, Simulator):
        raise MixtuneError(f"{type(sim).__name__} is not a simulator: it needs a method "
                           "returns(policy, theta, spec, reference, n_samples, seed)")
    returns, stable = sim.returns(policy, theta, spec, np.asarray(reference, dtype=float), int(n_samples), int(seed))
    returns = np.asarray(returns, dtype=float)
    if returns.ndim != 2 or returns.shape[1] != theta.shape[0] or returns.shape[0] < 1:
        raise MixtuneError(f"{type(sim).__name__}.returns gave an array of shape {returns.shape}; "
                           f"it must be (samples, {theta.shape[0]} thetas)")
    unstable = np.full(theta.shape[0], np.nan) if stable is None else 1.0 - np.asarray(stable, dtype=float).mean(axis=0)
    return ModelBasedCost.from_returns(theta, returns, unstable, float("nan"), "simulator")


class _Polynomials:
    """Sampled ``(num, den)`` pairs in the shape the cost engine takes (like ``ModelSamples``)."""

    def __init__(self, num, den, noise_variance):
        self.num, self.den, self.noise_variance = num, den, float(noise_variance)

    def input_polynomials(self):
        return self.num, self.den

    @property
    def unstable_fraction(self) -> float:
        return float(1.0 - batched_is_stable(self.den).mean())


class LTISimulator:
    """A discrete-time SISO system as the model: a :class:`control.TransferFunction` (or
    ``(num, den)`` in ``z^-1``), with optional parameter uncertainty.

    Parameters
    ----------
    system : control.TransferFunction or (num, den)
    uncertainty : float or callable, optional
        A float: the relative standard deviation of independent Gaussian
        perturbations of every non-zero coefficient (``b`` and ``a_1 ...``); a
        callable ``rng -> (num, den)``: one sampled variant. ``None``: the system
        is trusted as it is (every variant equal).
    noise_variance : float
        Variance of white output noise; its expected cost is added in closed form
        (the cost must be quadratic and the policy linear).
    """

    def __init__(self, system, uncertainty=None, noise_variance: float = 0.0):
        if isinstance(system, tuple) and len(system) == 2:
            num, den = (np.asarray(p, dtype=float).ravel() for p in system)
        else:
            m = from_transfer_function(system)
            num, den = m.b, m.a
        if den.size == 0 or den[0] == 0:
            raise MixtuneError("the simulator's denominator must start with a non-zero a_0")
        self.num, self.den = num / den[0], den / den[0]
        if uncertainty is not None and not callable(uncertainty) and not (np.isfinite(uncertainty) and uncertainty >= 0):
            raise MixtuneError(f"uncertainty={uncertainty!r} must be a relative sd >= 0 or a callable rng -> (num, den)")
        if not (np.isfinite(noise_variance) and noise_variance >= 0):
            raise MixtuneError(f"noise_variance={noise_variance} must be >= 0")
        self.uncertainty, self.noise_variance = uncertainty, float(noise_variance)

    def _variants(self, n, seed):
        if self.uncertainty is None or (not callable(self.uncertainty) and self.uncertainty == 0):
            return np.tile(self.num, (n, 1)), np.tile(self.den, (n, 1))
        nums, dens = [], []
        for rng in _variant_rngs(seed, n):
            if callable(self.uncertainty):
                b, a = (np.asarray(p, dtype=float).ravel() for p in self.uncertainty(rng))
            else:
                s = float(self.uncertainty)
                b = self.num * (1 + s * rng.standard_normal(self.num.size))
                a = self.den.copy()
                a[1:] *= 1 + s * rng.standard_normal(a.size - 1)
            nums.append(b / a[0])
            dens.append(a / a[0])
        width = max(len(p) for p in nums + dens)
        pad = lambda rows: np.array([np.pad(r, (0, width - r.size)) for r in rows])  # noqa: E731
        return pad(nums), pad(dens)

    def returns(self, policy, theta, spec, reference, n_samples, seed):
        num, den = self._variants(int(n_samples), seed)
        noise = "exact" if self.noise_variance > 0 else "none"
        mb = model_based_cost(_Polynomials(num, den, self.noise_variance), policy, theta, spec, reference, noise=noise)
        stable = None if not policy.linear else np.broadcast_to(1.0 - mb.unstable_fraction, mb.returns.shape)
        return mb.returns, stable


class CallableSimulator:
    """A Python callable as the model: ``fn(theta, rng) -> returns``.

    ``fn`` gets the thetas (``K x d``) and one variant's generator (the same
    generator state for the same seed and variant, so draws of parameters,
    initial states and noise are common to every theta) and returns ``K`` returns.
    """

    def __init__(self, fn: Callable):
        if not callable(fn):
            raise TypeError("CallableSimulator needs a callable fn(theta, rng) -> returns")
        self.fn = fn

    def returns(self, policy, theta, spec, reference, n_samples, seed):
        rows = []
        for rng in _variant_rngs(seed, n_samples):
            r = np.asarray(self.fn(theta, rng), dtype=float).reshape(-1)
            if r.size != theta.shape[0]:
                raise MixtuneError(f"the simulator callable returned {r.size} values for {theta.shape[0]} thetas")
            rows.append(r)
        return np.array(rows), None


class GymSimulator:
    """A Gymnasium environment with its own (sampled) parameters as the model.

    ``make_env(rng) -> gymnasium.Env`` builds one sampled variant; each theta is run
    for ``L`` steps from a reset seeded by the variant's generator (the same start
    for every theta), and its return is computed from the observed signals with the
    study's cost, like a plant query. ``output``: as :class:`~mixtune.envs.GymPlant`
    (``None``: the whole observation, for state feedback).
    """

    def __init__(self, make_env: Callable, output=0):
        if not callable(make_env):
            raise TypeError("GymSimulator needs a callable make_env(rng) -> gymnasium.Env")
        self.make_env, self.output = make_env, output

    def returns(self, policy, theta, spec, reference, n_samples, seed):
        from .envs import GymPlant

        out = np.empty((int(n_samples), theta.shape[0]))
        for i, rng in enumerate(_variant_rngs(seed, n_samples)):
            env = self.make_env(rng)
            start = int(rng.integers(2**31))
            for k in range(theta.shape[0]):
                plant = GymPlant(env, output=self.output, seed=start)  # the same reset for every theta
                tr = plant.run(policy, theta[k], spec.L, reference)
                out[i, k] = float(spec.returns(spec.stage_costs(tr.y, tr.u, tr.r)))
        return out, None
