"""The closed-loop simulation used by every part of mixtune.

One loop over time, vectorised over models x thetas: the plant queries, the
Monte Carlo cost engine (5.34)-(5.35), the exact expected cost and the
moment checks all call :func:`simulate`.

Plant convention: the measured output is ``y_t = x_t + e_t`` with
``A(q) x_t = B(q) u_t`` (``B`` strictly proper, so ``u_t`` may use ``y_t``) and the
policy sees the measured ``y_t``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import MixtuneError
from .policies import Policy
from .sysid._polynomial import stable_coefficient_major

__all__ = ["Trajectory", "reference_signal", "simulate", "expected_stage_costs", "closed_loop_stable", "stability_interval"]


@dataclass
class Trajectory:
    """Closed-loop signals, each of shape ``batch x thetas x L``."""

    y: np.ndarray
    u: np.ndarray
    x: np.ndarray  # noise-free plant output (a stepped plant: the measured output)
    r: np.ndarray  # reference, shape ``L``
    terminated: bool = False  # the plant ended the run early (the rest holds the last values)
    #: ``A_p A_c + B_p B_c``, coefficient-major (``m x batch x K``), when the loop was simulated through it
    characteristic: np.ndarray | None = None


def reference_signal(reference, L: int) -> np.ndarray:
    """The reference as ``L`` samples: a scalar is a constant (step) reference."""
    r = np.asarray(reference, dtype=float)
    if r.ndim == 0:
        r = np.full(int(L), float(r))
    if r.shape != (L,) or not np.all(np.isfinite(r)):
        raise MixtuneError(f"the reference has {r.size} samples but the horizon L is {L}; pass a scalar or L finite samples")
    return r


def _check_polys(num, den):
    num = np.asarray(num, dtype=float)
    den = np.asarray(den, dtype=float)
    if np.any(num[..., 0] != 0):
        raise MixtuneError(
            "the plant has direct feedthrough (b_0 != 0), which makes the loop algebraic; "
            "closed-loop simulation needs a delay of at least one sample (nk >= 1)"
        )
    if not np.allclose(den[..., 0], 1.0):
        raise MixtuneError("the plant denominator must be monic (a_0 = 1)")
    return num, den


def simulate(num, den, policy: Policy, theta, L: int, reference=1.0, noise=None, actuator=None,
             inputs: bool = True) -> Trajectory:
    """Simulate ``L`` steps of the closed loop from rest.

    Parameters
    ----------
    num, den : array_like, shape ``batch x nb`` and ``batch x na``
        Plant numerator ``B`` (``b_0 = 0``) and monic denominator ``A`` in ``z^-1``;
        one row per model (or 1-D for one plant).
    policy : Policy
    theta : array_like, shape ``K x d``
    L : int
    reference : float or array of ``L``
    noise : array_like of shape ``... x L``, optional
        Output noise ``e_t`` added to the measured output; its leading axes
        broadcast with ``batch x K`` (e.g. ``runs x K x L`` for many noisy runs).
    actuator : callable, optional
        Static input nonlinearity (e.g. ``lambda u: np.clip(u, -0.3, 0.3)``): the
        plant receives ``actuator(u_t)`` while the policy keeps its own ``u_t``
        (a Hammerstein plant; ``Trajectory.u`` is what the policy commanded).
    inputs : bool, default True
        ``False`` lets the noise-free loop of a linear policy skip the input
        (``Trajectory.u`` is then ``None``): for a cost that ignores it.
    """
    num, den = _check_polys(num, den)
    theta = policy.check_theta(theta)
    L = int(L)
    r = reference_signal(reference, L)
    batch = np.broadcast_shapes(num.shape[:-1], den.shape[:-1])
    shape = batch + (theta.shape[0],)
    if noise is None and actuator is None:
        polys = _controller_polynomials(policy, theta)
        if polys is not None:
            return _simulate_lti(num, den, *polys, r, shape, inputs)
    if noise is not None:
        shape = np.broadcast_shapes(shape, np.shape(noise)[:-1])
    # Lag coefficients stacked newest-last, each broadcastable to ``batch x K``: one einsum over the
    # lags per step (a handful of numpy calls per step instead of one per lag and step).
    nbl, nal = num.shape[-1] - 1, den.shape[-1] - 1
    cb = np.moveaxis(num[..., :0:-1], -1, 0)[..., None]  # b_nb .. b_1
    ca = np.moveaxis(-den[..., :0:-1], -1, 0)[..., None]  # -a_na .. -a_1
    e = None if noise is None else np.broadcast_to(np.asarray(noise, dtype=float), shape + (L,))
    # time-major buffers, so that the last lags are one contiguous slab
    x = np.zeros((L,) + shape)
    y = np.zeros((L,) + shape)
    u = np.zeros((L,) + shape)
    ua = u if actuator is None else np.zeros((L,) + shape)  # what the plant receives
    state = policy.initial_state(shape)
    with np.errstate(over="ignore", invalid="ignore"):
        for t in range(L):
            kb, ka = min(nbl, t), min(nal, t)
            acc = x[t]
            if kb:
                acc += np.einsum("l...,l...->...", cb[nbl - kb :], ua[t - kb : t])
            if ka:
                acc += np.einsum("l...,l...->...", ca[nal - ka :], x[t - ka : t])
            yt = acc if e is None else acc + e[..., t]
            y[t] = yt
            u[t], state = policy.step(theta, yt, r[t], state)
            if actuator is not None:
                ua[t] = actuator(u[t])
    x, y, u = (np.moveaxis(a, 0, -1) for a in (x, y, u))
    return Trajectory(y=y, u=u, x=x, r=r)


def _controller_polynomials(policy: Policy, theta):
    """``(B_c, A_c)`` of a linear time-invariant policy with a monic ``A_c``, else ``None``."""
    if not policy.linear:
        return None
    try:
        bc, ac = policy.controller_polynomials(theta)
    except NotImplementedError:
        return None
    bc, ac = np.asarray(bc, dtype=float), np.asarray(ac, dtype=float)
    return (bc, ac) if np.allclose(ac[:, 0], 1.0) else None


def _lagged_sum(coef, sig, L, out=None):
    """``out_t = sum_k coef_k sig_(t-k)`` along the leading (time) axis; ``coef`` is ``K x n``."""
    shape = (L,) + np.broadcast_shapes(sig.shape[1:], coef.shape[:1])
    if out is None:
        out = np.empty(shape)
    np.multiply(sig, coef[:, 0], out=out)
    for k in range(1, min(coef.shape[1], L)):
        out[k:] += sig[: L - k] * coef[:, k]
    return out


def _simulate_lti(num, den, bc, ac, r, shape, inputs=True) -> Trajectory:
    """The noise-free loop of a linear policy through its characteristic polynomial.

    ``(A_p A_c + B_p B_c) y = B_p B_c r`` and ``A_c u = B_c (r - y)``: one recursion of
    ``deg(A_p A_c + B_p B_c)`` lags per step instead of the plant's and the policy's, the
    reference filtered once per model, the input recovered by the controller filter.
    Equal to the step-by-step loop up to rounding (a test)."""
    L = r.size
    char = _characteristic(num, den, bc, ac)  # nc x batch x K, monic
    nl = char.shape[0] - 1
    cc = -char[:0:-1]  # -c_nl .. -c_1
    # B_p r once per model (time-major), then the controller numerator, straight into y
    bpr = _lagged_sum(num.reshape(-1, num.shape[-1]), r[:, None], L).reshape((L,) + num.shape[:-1] + (1,))
    y = np.empty((L,) + shape)
    _lagged_sum(bc, np.broadcast_to(bpr, (L,) + shape[:-1] + (1,)), L, out=y)
    with np.errstate(over="ignore", invalid="ignore"):
        for t in range(1, L):
            k = min(nl, t)
            y[t] += np.einsum("l...,l...->...", cc[nl - k :], y[t - k : t])
        u = None
        if inputs:
            err = np.subtract(r.reshape((L,) + (1,) * len(shape)), y)
            u = _lagged_sum(bc, err, L) if bc.shape[1] > 1 else np.multiply(err, bc[:, 0], out=err)
            na, tmp, nac = ac.shape[1] - 1, np.empty(shape), -ac
            for t in range(1, L):
                for i in range(1, min(na, t) + 1):
                    u[t] += np.multiply(u[t - i], nac[:, i], out=tmp)
            u = np.moveaxis(u, 0, -1)
    y = np.moveaxis(y, 0, -1)
    return Trajectory(y=y, u=u, x=y, r=r, characteristic=char)


def _characteristic(num, den, bc, ac):
    """``A_p A_c + B_p B_c``, coefficient-major: shape ``m x batch x K``."""
    na, nb = den.shape[-1], num.shape[-1]
    m = max(na + ac.shape[1], nb + bc.shape[1]) - 1
    batch = np.broadcast_shapes(num.shape[:-1], den.shape[:-1])
    char = np.zeros((m,) + batch + (ac.shape[0],))
    for poly, ctrl, n in ((den, ac, na), (num, bc, nb)):
        pt = np.moveaxis(poly, -1, 0)[..., None]  # n x batch x 1
        for k in range(ctrl.shape[1]):
            char[k : k + n] += pt * ctrl[:, k]
    return char


def expected_stage_costs(num, den, policy: Policy, theta, L: int, noise_variance: float, reference=1.0,
                         u_weight: float = 0.0, noise_impulse=None):
    """Exact ``E[(y_t - r_t)^2 + u_weight u_t^2]`` over output noise for a linear policy.

    The loop is linear in the reference and the noise, so ``y_t`` is the
    noise-free response plus ``sum_k h_{t-k} e_k`` with ``h`` the closed-loop
    response of ``y`` to a unit noise impulse: the expected cost is the squared
    deterministic error plus ``sigma2 * sum_{j<=t} h_j^2``. The input is linear in
    them too, with its own impulse response ``g``: ``E[u_t^2] = u_t^2 + sigma2 * sum_{j<=t} g_j^2``.
    ``noise_impulse`` (``L`` samples): for coloured noise ``e = F w`` with ``w`` white of variance
    ``noise_variance``, the response of ``F`` to a unit impulse (default: the impulse, white noise).
    """
    if not policy.linear:
        raise MixtuneError(
            f"{type(policy).__name__} is not linear, so its expected cost has no closed form; "
            "estimate it by Monte Carlo (many noisy runs) instead"
        )
    det = simulate(num, den, policy, theta, L, reference)
    if noise_impulse is None:
        noise_impulse = np.zeros(L)
        noise_impulse[0] = 1.0
    resp = simulate(num, den, policy, theta, L, 0.0, noise=noise_impulse)
    with np.errstate(over="ignore", invalid="ignore"):
        c = (det.y - det.r) ** 2 + float(noise_variance) * np.cumsum(resp.y**2, axis=-1)
        if u_weight:
            c = c + u_weight * (det.u**2 + float(noise_variance) * np.cumsum(resp.u**2, axis=-1))
        return c


def closed_loop_stable(num, den, policy: Policy, theta) -> np.ndarray:
    """Asymptotic stability of the closed loop (``batch x K`` booleans).

    Characteristic polynomial ``A_p A_c + B_p B_c`` with ``u = B_c/A_c (r - y)``.
    """
    num, den = _check_polys(num, den)
    bc, ac = policy.controller_polynomials(policy.check_theta(theta))
    return stable_coefficient_major(_characteristic(num, den, bc, ac))


def stability_interval(num, den, policy: Policy, lo: float = -2.0, hi: float = 2.0, n: int = 4001):
    """Interval(s) of a scalar theta for which the closed loop is asymptotically stable.

    Scans ``n`` points of ``[lo, hi]`` and refines each boundary by bisection;
    returns a list of ``(start, end)`` tuples.
    """
    grid = np.linspace(lo, hi, n)
    st = closed_loop_stable(num, den, policy, grid)
    st = np.asarray(st).reshape(-1)

    def refine(a, b, sa):
        for _ in range(60):
            mid = 0.5 * (a + b)
            if bool(closed_loop_stable(num, den, policy, [mid]).reshape(-1)[0]) == sa:
                a = mid
            else:
                b = mid
        return 0.5 * (a + b)

    out, start = [], (grid[0] if st[0] else None)
    for i in range(1, n):
        if st[i] and not st[i - 1]:
            start = refine(grid[i], grid[i - 1], True)
        elif st[i - 1] and not st[i]:
            out.append((start, refine(grid[i - 1], grid[i], True)))
            start = None
    if start is not None:
        out.append((start, grid[-1]))
    return out
