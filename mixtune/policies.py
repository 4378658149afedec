"""Feedback policies ``u_t = pi(phi_t, theta, y_t)``, vectorised over many ``theta``.

A policy is stepped once per sample by :func:`mixtune.closed_loop.simulate`:
``u, state = policy.step(theta, y, r, state)``, where ``y`` and ``r`` are arrays of
the batch shape (``models x thetas``) and ``theta`` has shape ``thetas x d``.
Linear time-invariant policies also give their transfer function from the
error ``r - y`` to ``u`` (:meth:`Policy.controller_polynomials`), which yields
closed-loop poles and stability margins.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from .errors import MixtuneError

__all__ = [
    "Policy",
    "Proportional",
    "ThesisIntegrator",
    "Integrator",
    "PI",
    "PID",
    "CallablePolicy",
    "Relay",
    "LQRPolicy",
    "lqr_gain",
    "POLICIES",
    "get_policy",
]


class Policy:
    """Base class. Subclasses set ``n_params``, ``param_names`` and implement ``step``."""

    n_params = 1
    param_names: tuple[str, ...] = ("theta",)
    linear = True
    name = "policy"

    def check_theta(self, theta) -> np.ndarray:
        """Return ``theta`` as an array ``K x d``; a scalar or 1-D array of scalars is accepted for ``d = 1``."""
        th = np.asarray(theta, dtype=float)
        if th.ndim == 0:
            th = th.reshape(1, 1)
        elif th.ndim == 1:
            th = th.reshape(-1, 1) if self.n_params == 1 else th.reshape(1, -1)
        if th.ndim != 2 or th.shape[1] != self.n_params:
            raise MixtuneError(
                f"{type(self).__name__} takes theta of dimension {self.n_params} "
                f"({', '.join(self.param_names)}), got an array of shape {np.shape(theta)}"
            )
        if not np.all(np.isfinite(th)):
            raise MixtuneError("theta contains NaN/inf; pass finite policy parameters")
        return th

    def initial_state(self, shape) -> dict:
        return {"u": np.zeros(shape), "i": np.zeros(shape), "e": np.zeros(shape)}

    def step(self, theta, y, r, state):  # pragma: no cover - abstract
        raise NotImplementedError

    def controller_polynomials(self, theta):
        """``(num, den)`` with ``u = num/den (r - y)`` (coefficients of ``z^-k``), batched over theta."""
        raise NotImplementedError(f"{type(self).__name__} is not a linear time-invariant policy")

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


def _p(theta, k=0):
    return theta[:, k]


class Proportional(Policy):
    """Proportional control ``u_t = theta (r_t - y_t)``, Eq. (5.32)."""

    name = "proportional"

    def step(self, theta, y, r, state):
        return _p(theta) * (r - y), state

    def controller_polynomials(self, theta):
        th = _p(theta)
        return th[:, None], np.ones((th.size, 1))


class ThesisIntegrator(Policy):
    """The thesis's "integrator" ``u_t = theta (u_{t-1} + r_t - y_t)``, Eq. (5.38), taken literally."""

    name = "thesis-integrator"

    def step(self, theta, y, r, state):
        u = _p(theta) * (state["u"] + r - y)
        state["u"] = u
        return u, state

    def controller_polynomials(self, theta):
        th = _p(theta)
        return th[:, None], np.column_stack([np.ones_like(th), -th])


class Integrator(Policy):
    """Conventional integral control ``u_t = u_{t-1} + theta (r_t - y_t)``."""

    name = "integrator"

    def step(self, theta, y, r, state):
        u = state["u"] + _p(theta) * (r - y)
        state["u"] = u
        return u, state

    def controller_polynomials(self, theta):
        th = _p(theta)
        return th[:, None], np.tile([1.0, -1.0], (th.size, 1))


class PI(Policy):
    """PI control ``u_t = kp e_t + ki sum_{s<=t} e_s`` with ``e = r - y``, ``theta = (kp, ki)``."""

    n_params = 2
    param_names = ("kp", "ki")
    name = "pi"

    def step(self, theta, y, r, state):
        e = r - y
        state["i"] = state["i"] + e
        return _p(theta, 0) * e + _p(theta, 1) * state["i"], state

    def controller_polynomials(self, theta):
        kp, ki = _p(theta, 0), _p(theta, 1)
        return np.column_stack([kp + ki, -kp]), np.tile([1.0, -1.0], (kp.size, 1))


class PID(Policy):
    """PID control ``u_t = kp e_t + ki sum e + kd (e_t - e_{t-1})``, ``theta = (kp, ki, kd)``."""

    n_params = 3
    param_names = ("kp", "ki", "kd")
    name = "pid"

    def step(self, theta, y, r, state):
        e = r - y
        state["i"] = state["i"] + e
        u = _p(theta, 0) * e + _p(theta, 1) * state["i"] + _p(theta, 2) * (e - state["e"])
        state["e"] = e
        return u, state

    def controller_polynomials(self, theta):
        kp, ki, kd = _p(theta, 0), _p(theta, 1), _p(theta, 2)
        num = np.column_stack([kp + ki + kd, -kp - 2 * kd, kd])
        return num, np.tile([1.0, -1.0], (kp.size, 1))


class Relay(Policy):
    """A relay with hysteresis (Astrom & Hagglund 1984), ``theta = (d, h)``: ``u_t = d`` when
    ``e_t = r_t - y_t > h``, ``-d`` when ``e_t < -h``, else ``u_{t-1}``; it starts at ``+d``.
    Its limit cycle gives the ultimate gain and period (:func:`mixtune.strategies.rules.relay_analysis`)."""

    n_params = 2
    param_names = ("amplitude", "hysteresis")
    linear = False
    name = "relay"

    def initial_state(self, shape) -> dict:
        return {"u": np.full(shape, np.nan)}

    def step(self, theta, y, r, state):
        d, h = _p(theta, 0), _p(theta, 1)
        e = r - y
        prev = np.where(np.isnan(state["u"]), d, state["u"])
        u = np.where(e > h, d, np.where(e < -h, -d, prev))
        state["u"] = u
        return u, state


class CallablePolicy(Policy):
    """A user policy ``fn(theta, y, r, u_prev) -> u`` (vectorised over the batch).

    ``theta`` is passed with shape ``K x d``; ``y``, ``r`` and ``u_prev`` have the batch
    shape whose last axis runs over the ``K`` thetas.

    Examples
    --------
    >>> import numpy as np
    >>> sat = CallablePolicy(lambda th, y, r, u: np.clip(th[:, 0] * (r - y), -1, 1))
    >>> u, _ = sat.step(np.array([[10.0]]), np.zeros(1), np.ones(1), sat.initial_state(1))
    >>> u.tolist()
    [1.0]
    """

    linear = False
    name = "callable"

    def __init__(self, fn: Callable, n_params: int = 1, linear: bool = False):
        if not callable(fn):
            raise TypeError(f"fn must be callable, got {type(fn).__name__}")
        self.fn = fn
        self.n_params = int(n_params)
        self.param_names = tuple(f"theta{i}" for i in range(self.n_params))
        self.linear = bool(linear)

    def step(self, theta, y, r, state):
        u = np.broadcast_to(np.asarray(self.fn(theta, y, r, state["u"]), dtype=float), np.shape(y)).copy()
        state["u"] = u
        return u, state


def lqr_gain(A, B, theta, r: float = 1.0, index=None) -> np.ndarray:
    """LQR state feedback ``u = -K x`` for weights ``Q = diag(q)``, ``R = r``, ``log10 q[index] = theta``.

    ``theta`` holds ``log10`` of the diagonal entries ``index`` of ``Q`` (default: the
    first ``len(theta)`` states); the other entries are 1. Solves the discrete
    algebraic Riccati equation (scipy); ``K`` equals :func:`control.dlqr`'s.
    """
    A, B = np.atleast_2d(np.asarray(A, dtype=float)), np.asarray(B, dtype=float).reshape(np.shape(A)[0], -1)
    th = np.asarray(theta, dtype=float).ravel()
    n = A.shape[0]
    idx = np.arange(th.size) if index is None else np.asarray(index, dtype=int).ravel()
    if th.size > n or idx.size != th.size or np.any((idx < 0) | (idx >= n)) or not np.all(np.isfinite(th)):
        raise MixtuneError(f"theta must hold at most {n} finite log10 weights (one per weighted state), "
                           f"got {th.tolist()}")
    q = np.ones(n)
    q[idx] = 10.0**th
    from scipy import linalg  # here, not at import: the study's light commands read policies, not LQR

    R = np.atleast_2d(float(r))
    try:
        P = linalg.solve_discrete_are(A, B, np.diag(q), R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise MixtuneError(f"no stabilising LQR solution for theta = {th.tolist()} ({exc}); is (A, B) stabilisable?") from None
    return np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)


class LQRPolicy(Policy):
    """State feedback ``u = -K(theta) x`` with ``K`` the LQR gain of a design model ``(A, B)``.

    ``theta`` holds ``log10`` of the weighted states' entries of ``Q`` (``index``, default
    every state); ``R = r``. The policy measures the whole state: ``y`` has the batch
    shape plus a last axis of ``n`` states, and ``u`` the batch shape (one input).
    Gains are solved once per distinct theta (a Riccati equation each) and cached.

    Examples
    --------
    >>> import numpy as np
    >>> pol = LQRPolicy(np.array([[1.1]]), np.array([[1.0]]))
    >>> u, _ = pol.step(np.array([[0.0], [2.0]]), np.ones((2, 1)), 0.0, pol.initial_state((2,)))
    >>> bool(abs(u[1]) > abs(u[0]))        # a heavier state weight acts harder
    True
    """

    linear = False  # linear in the state, but not a SISO error-feedback transfer function
    state_feedback = True
    name = "lqr"

    def __init__(self, A, B, index=None, r: float = 1.0, state_names=None):
        self.A = np.atleast_2d(np.asarray(A, dtype=float))
        n = self.A.shape[0]
        self.B = np.asarray(B, dtype=float).reshape(n, -1)
        if self.A.shape != (n, n) or self.B.shape[1] != 1:
            raise MixtuneError(f"LQRPolicy needs a square A and a single-input B, got A {self.A.shape}, B {self.B.shape}")
        self.index = tuple(range(n)) if index is None else tuple(int(i) for i in np.ravel(index))
        self.r = float(r)
        names = state_names or tuple(f"x{i}" for i in range(n))
        self.n_params = len(self.index)
        self.param_names = tuple(f"log10_q_{names[i]}" for i in self.index)
        self.n_states = n
        self._gains: dict = {}

    def gains(self, theta) -> np.ndarray:
        """``K x n`` gains, one row per theta."""
        theta = self.check_theta(theta)
        out = np.empty((theta.shape[0], self.n_states))
        for i, th in enumerate(theta):
            key = th.tobytes()
            if key not in self._gains:
                if len(self._gains) > 4096:
                    self._gains.clear()
                self._gains[key] = lqr_gain(self.A, self.B, th, self.r, self.index)[0]
            out[i] = self._gains[key]
        return out

    def step(self, theta, y, r, state):
        u = -np.einsum("kn,...kn->...k", self.gains(theta), np.asarray(y, dtype=float))
        state["u"] = u
        return u, state

    def __repr__(self) -> str:
        return f"LQRPolicy(n_states={self.n_states}, index={self.index}, r={self.r})"


POLICIES = {
    "proportional": Proportional,
    "thesis-integrator": ThesisIntegrator,
    "integrator": Integrator,
    "pi": PI,
    "pid": PID,
}


def get_policy(policy) -> Policy:
    """Resolve a policy given by name or instance."""
    if isinstance(policy, Policy):
        return policy
    if isinstance(policy, str) and policy.lower() in POLICIES:
        return POLICIES[policy.lower()]()
    raise MixtuneError(f"unknown policy {policy!r}; choose one of {', '.join(POLICIES)} or pass a Policy")
