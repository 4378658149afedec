"""Analytic moment propagation of the return, Sec. 5.2, Eqs. (5.15)-(5.29).

For a FIR posterior ``h ~ N(h_hat, Sigma)`` (``y_t = sum_k h_k u_{t-k} + e_t``,
Eq. (5.8)) and a policy, two approximations of the distribution of the return
``J = sum_{t<T} (y_t - r_t)^2`` over ``T`` steps from rest:

* :func:`propagate_first_order` follows the thesis literally: Gaussian ``y_t``
  and ``u_t`` treated as mutually independent and independent of ``h``
  ((5.23)-(5.24), iterated), the policy linearised in the current output and
  its own memory ((5.20)-(5.22)), costs linearised ((5.25)), with the corrected
  ``E[c_t] = (y_hat_t - r_t)^2`` (erratum 3) and ``Var[J] = sum Var[c_t]`` (5.29).
* :func:`propagate_second_order` linearises the whole trajectory in
  ``z = (h, e)`` jointly, which keeps the covariances between steps and between
  inputs and ``h``, and then uses the exact moments of a quadratic form of a
  Gaussian: ``E[J] = sum (m_t^2 + C_tt)``, ``Var[J] = 2 tr(C^2) + 4 m' C m``.

Two distribution fits of ``J`` from propagated moments: a Gaussian and a scaled
noncentral chi-square (:func:`chi2_from_moments`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats

from ._validation import check_random_state
from .closed_loop import simulate
from .policies import Policy
from .sysid import sample_gaussian
from .errors import MixtuneError

__all__ = [
    "FIRPosterior",
    "Moments",
    "propagate_first_order",
    "propagate_second_order",
    "monte_carlo_returns",
    "chi2_from_moments",
    "distances",
]


@dataclass
class FIRPosterior:
    """``h ~ N(mean, cov)`` of a FIR model ``y_t = sum_{k=1}^n h_k u_{t-k} + e_t``, ``e ~ N(0, noise_variance)``."""

    mean: np.ndarray
    cov: np.ndarray
    noise_variance: float

    @classmethod
    def from_estimator(cls, est, noise_variance: float | None = None) -> "FIRPosterior":
        """From a fitted :class:`mixtune.sysid.FIR` with ``nk = 1``."""
        if getattr(est, "model_name", None) != "fir" or est.orders_.nk != 1:
            raise MixtuneError("moment propagation needs a FIR estimate with nk = 1 (y_t = sum_k h_k u_{t-k} + e_t)")
        nv = est.noise_variance_ if noise_variance is None else float(noise_variance)
        return cls(est.parameters_.copy(), est.covariance_.copy(), nv)

    @property
    def n(self) -> int:
        return self.mean.size


@dataclass
class Moments:
    """Propagated moments: per step (length ``T``) and of the return."""

    y_mean: np.ndarray
    y_var: np.ndarray
    u_mean: np.ndarray
    u_var: np.ndarray
    c_mean: np.ndarray
    c_var: np.ndarray
    j_mean: float
    j_var: float


def _step(policy, theta, y, r, state):
    st = {k: np.array(v, dtype=float) for k, v in state.items()}
    u, st = policy.step(theta, np.asarray(y, dtype=float), r, st)
    return np.asarray(u, dtype=float), st


def propagate_first_order(post: FIRPosterior, policy: Policy, theta: float, T: int = 10, reference=1.0,
                          eps: float = 1e-6) -> Moments:
    """The thesis's first-order propagation, Eqs. (5.16)-(5.29), with the square of (5.26) restored."""
    th = policy.check_theta(theta)
    r = np.broadcast_to(np.asarray(reference, dtype=float), (T,))
    h, S = post.mean, post.cov
    n = post.n
    u_m, u_v = np.zeros(T), np.zeros(T)
    y_m, y_v = np.zeros(T), np.zeros(T)
    state = policy.initial_state((1,))
    state_var = {k: np.zeros(1) for k in state}
    for t in range(T):
        lags = [t - k for k in range(1, n + 1)]
        um = np.array([u_m[s] if s >= 0 else 0.0 for s in lags])
        uv = np.array([u_v[s] if s >= 0 else 0.0 for s in lags])
        y_m[t] = h @ um  # (5.16), (5.23)
        # (5.17), (5.24) iterated: inputs independent of each other and of h
        y_v[t] = um @ S @ um + uv @ (np.diag(S) + h**2) + post.noise_variance
        # (5.20)-(5.22): linearise the policy in y_t and in its own memory (state),
        # each input taken independent of the others
        y_now = np.array([y_m[t]])
        u0, st0 = _step(policy, th, y_now, r[t], state)
        var_u = np.zeros(1)
        new_var = {k: np.zeros(1) for k in state}
        inputs = [("y", y_v[t])] + [(k, state_var[k]) for k in state]
        for name, var_in in inputs:
            if not np.any(var_in):
                continue
            if name == "y":
                (up, sp), (dn, sn) = (_step(policy, th, y_now + d, r[t], state) for d in (eps, -eps))
            else:
                (up, sp), (dn, sn) = (
                    _step(policy, th, y_now, r[t], dict(state, **{name: state[name] + d})) for d in (eps, -eps)
                )
            var_u = var_u + ((up - dn) / (2 * eps)) ** 2 * var_in
            for k in state:
                new_var[k] = new_var[k] + ((sp[k] - sn[k]) / (2 * eps)) ** 2 * var_in
        u_m[t], u_v[t] = float(u0[0]), float(var_u[0])
        state, state_var = st0, new_var
    c_m = (y_m - r) ** 2  # (5.26), erratum 3
    c_v = 4 * (y_m - r) ** 2 * y_v  # (5.27)
    return Moments(y_m, y_v, u_m, u_v, c_m, c_v, float(c_m.sum()), float(c_v.sum()))  # (5.28), (5.29)


def _trajectories(post: FIRPosterior, policy: Policy, theta, T: int, h, e, reference):
    """Measured outputs for FIR taps ``h`` (``M x n``) and noise ``e`` (``M x T``): ``M x T``."""
    m = h.shape[0]
    num = np.column_stack([np.zeros(m), h])
    den = np.ones((m, 1))
    traj = simulate(num, den, policy, policy.check_theta(theta), T, reference, noise=e[:, None, :])
    return traj.y[:, 0, :], traj.u[:, 0, :]


def propagate_second_order(post: FIRPosterior, policy: Policy, theta: float, T: int = 10, reference=1.0,
                           eps: float = 1e-6) -> Moments:
    """Joint linearisation of the trajectory in ``(h, e)`` plus exact Gaussian quadratic-form moments."""
    n = post.n
    r = np.broadcast_to(np.asarray(reference, dtype=float), (T,))
    dim = n + T
    z0 = np.zeros(dim)
    z0[:n] = post.mean
    pert = np.vstack([z0, z0 + eps * np.eye(dim), z0 - eps * np.eye(dim)])
    y, u = _trajectories(post, policy, theta, T, pert[:, :n], pert[:, n:], reference)
    jy = (y[1 : dim + 1] - y[dim + 1 :]).T / (2 * eps)  # T x dim
    ju = (u[1 : dim + 1] - u[dim + 1 :]).T / (2 * eps)
    cov_z = np.zeros((dim, dim))
    cov_z[:n, :n] = post.cov
    cov_z[n:, n:] = post.noise_variance * np.eye(T)
    cy = jy @ cov_z @ jy.T
    cu = ju @ cov_z @ ju.T
    mres = y[0] - r
    c_m = mres**2 + np.diag(cy)
    c_v = 2 * np.diag(cy) ** 2 + 4 * mres**2 * np.diag(cy)
    j_mean = float(c_m.sum())
    j_var = float(2 * np.sum(cy * cy) + 4 * mres @ cy @ mres)
    return Moments(y[0], np.diag(cy), u[0], np.diag(cu), c_m, c_v, j_mean, j_var)


def monte_carlo_returns(post: FIRPosterior, policy: Policy, theta: float, T: int = 10, reference=1.0,
                        size: int = 10000, random_state=None) -> np.ndarray:
    """Returns of ``size`` closed-loop runs, each with a model ``h ~ N(h_hat, Sigma)`` and its own noise."""
    rng = check_random_state(random_state)
    h = sample_gaussian(post.mean, post.cov, size, rng)
    e = np.sqrt(post.noise_variance) * rng.standard_normal((size, T))
    y, _ = _trajectories(post, policy, theta, T, h, e, reference)
    r = np.broadcast_to(np.asarray(reference, dtype=float), (T,))
    return np.sum((y - r) ** 2, axis=-1)


def chi2_from_moments(mean: float, var: float, dof: int):
    """A scaled noncentral chi-square ``a * chi2_k(lam)`` with the given mean and variance.

    ``k = dof`` (the horizon ``T``: ``J`` is a sum of ``T`` squares); ``a`` and
    ``lam`` solve ``a (k + lam) = mean`` and ``2 a^2 (k + 2 lam) = var``, taking
    the root with the larger noncentrality. When no ``lam >= 0`` fits
    (``mean^2 < k var / 2``, a return more dispersed than ``k`` squares allow),
    it falls back to a central ``a * chi2_nu`` with ``nu = 2 mean^2 / var``.
    Returns a frozen SciPy distribution.
    """
    if mean <= 0 or var <= 0:
        raise MixtuneError(f"a chi-square fit needs a positive mean and variance, got {mean}, {var}")
    disc = mean**2 - dof * var / 2.0
    if disc >= 0:
        a = (mean - np.sqrt(disc)) / dof
        lam = max(mean / a - dof, 0.0)
        return stats.ncx2(df=dof, nc=lam, scale=a) if lam > 0 else stats.chi2(df=dof, scale=a)
    return stats.chi2(df=2 * mean**2 / var, scale=var / (2 * mean))


def distances(samples: np.ndarray, dist) -> tuple[float, float]:
    """Kolmogorov-Smirnov statistic and Wasserstein-1 distance between Monte Carlo samples and a distribution."""
    samples = np.sort(np.asarray(samples, dtype=float))
    ks = float(stats.kstest(samples, dist.cdf).statistic)
    q = dist.ppf((np.arange(samples.size) + 0.5) / samples.size)
    w1 = float(stats.wasserstein_distance(samples, q))
    return ks, w1
