"""Prediction-error minimisation for ARMAX, OE and Box-Jenkins models, Eqs. (3.23)-(3.33).

The one-step prediction error of the general structure is

    eps(t) = D(q)/C(q) * (A(q) y(t) - B(q)/F(q) u(t)),

computed from zero initial conditions. It is minimised by Levenberg-Marquardt
from several starts: a linear initialisation (ARX / Hannan-Rissanen) and random
perturbations of it. The filter denominators ``C`` and ``F`` (and ``D``, whose
inverse shapes the noise model) are kept stable by reflecting roots outside
the unit circle into it.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares

from .._validation import check_io, check_order, check_random_state
from ._polynomial import Orders, lfilter
from .base import PolynomialEstimator
from .linear import regressors
from ..errors import MixtuneError

__all__ = ["ARMAX", "OE", "BJ", "prediction_errors", "stabilize"]


def stabilize(p: np.ndarray) -> np.ndarray:
    """Reflect the roots of the monic polynomial ``p`` (in ``z^-1``) that lie
    outside the unit circle to ``1/conj(z)``; stable polynomials are returned as is."""
    p = np.asarray(p, dtype=float)
    if p.size <= 1:
        return p
    r = np.roots(p)
    bad = np.abs(r) >= 1.0
    if not bad.any():
        return p
    r[bad] = 1.0 / np.conj(r[bad]) * (1 - 1e-9)
    return np.real(np.poly(r))


def prediction_errors(polys: dict, u: np.ndarray, y: np.ndarray) -> np.ndarray:
    """One-step prediction errors of the general structure (zero initial conditions)."""
    v = lfilter(polys["a"], [1.0], y) - lfilter(polys["b"], polys["f"], u)
    return lfilter(polys["d"], polys["c"], v)


def _ls(phi, y):
    theta, *_ = np.linalg.lstsq(phi, y, rcond=None)
    return theta


class _PEMEstimator(PolynomialEstimator):
    """PEM estimator for the general structure with ``A, B, C, D, F``."""

    def _init_theta(self, orders: Orders, u, y) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def _stable_polys(self, orders: Orders, theta):
        polys = orders.unpack(theta)
        for key in ("c", "d", "f"):
            polys[key] = stabilize(polys[key])
        return polys

    def _pack(self, orders: Orders, polys) -> np.ndarray:
        parts = [polys["a"][1:], polys["b"][orders.nk :], polys["c"][1:], polys["d"][1:], polys["f"][1:]]
        return np.concatenate(parts)

    def fit(self, u, y):
        """Estimate the model by PEM from ``u`` and ``y``; returns ``self``."""
        if isinstance(u, (list, tuple)) and len(u) > 1 and np.ndim(u[0]) == 1:
            raise MixtuneError(f"{self.model_name.upper()} by PEM fits one record, got {len(u)}; identify in one "
                               "experiment, or use ARX / FIR, which fit several records run from rest")
        if isinstance(u, (list, tuple)) and len(u) == 1 and np.ndim(u[0]) == 1:
            u, y = u[0], y[0]
        orders = self._validated_orders()
        if orders.nb == 0:
            raise MixtuneError("nb must be >= 1: a model without input coefficients cannot be identified")
        n = orders.n_params
        n_starts = check_order(self.n_starts, "n_starts", minimum=1)
        u, y = check_io(u, y)
        if u.size <= 2 * n + orders.nk:
            raise MixtuneError(
                f"{self.model_name.upper()} with {n} parameters needs more than {2 * n + orders.nk} samples "
                f"but the data have {u.size}; collect more data or lower the orders"
            )
        rng = check_random_state(self.random_state)

        def residual(theta):
            e = prediction_errors(self._stable_polys(orders, theta), u, y)
            return e if np.all(np.isfinite(e)) else np.full(u.size, 1e150)

        theta0 = self._init_theta(orders, u, y)
        theta0 = self._pack(orders, self._stable_polys(orders, theta0))
        starts = [theta0]
        scale = np.maximum(np.abs(theta0), 0.1)
        for _ in range(n_starts - 1):
            starts.append(self._pack(orders, self._stable_polys(orders, theta0 + 0.3 * scale * rng.standard_normal(n))))
        best = None
        for x0 in starts:
            res = least_squares(residual, x0, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=200 * (n + 1))
            if best is None or res.cost < best.cost:
                best = res
        theta = self._pack(orders, self._stable_polys(orders, best.x))
        eps = residual(theta)
        sigma2 = float(np.mean(eps**2))  # Eq. (3.33)
        jac = best.jac
        cov = sigma2 * np.linalg.pinv(jac.T @ jac)
        self.n_iter_ = int(best.nfev)
        self.jitter_ = 0.0
        self.kernel_name_ = "none"
        return self._finish(orders, theta, cov, sigma2, u, y)


def _hannan_rissanen(y, u, na, nb, nc, nk):
    """Linear initialisation of an ARMAX model: high-order ARX residuals as the noise regressor."""
    n = y.size
    order = int(min(max(3 * (na + nb + nc), 10), max(n // 4, 1)))
    phi_hi = regressors(u, y, order, order if nb else 0, nk)
    e_hat = y - phi_hi @ _ls(phi_hi, y)
    phi = regressors(u, y, na, nb, nk)
    if nc:
        ephi = regressors(e_hat, e_hat, nc, 0, 1)
        phi = np.column_stack([phi, -ephi])  # C e: +c_i e(t-i) ; regressors gives -e lags
    return _ls(phi, y)


class ARMAX(_PEMEstimator):
    """ARMAX model ``A(q) y(t) = B(q) u(t-nk) + C(q) e(t)``, Eq. (3.20).

    Parameters
    ----------
    na, nb, nc : int
        Orders of ``A``, ``B`` and ``C``.
    nk : int, default 1
        Input delay.
    n_starts : int, default 4
        Number of starts of the PEM search (the Hannan-Rissanen initialisation plus perturbations).
    random_state : int, Generator or None
        Seed of the perturbed starts.
    """

    model_name = "armax"

    def __init__(self, na=2, nb=2, nc=2, nk=1, n_starts=4, random_state=0):
        self.na, self.nb, self.nc, self.nk = na, nb, nc, nk
        self.n_starts = n_starts
        self.random_state = random_state

    def _orders(self):
        return Orders(na=self.na, nb=self.nb, nc=self.nc, nk=self.nk)

    def _init_theta(self, orders, u, y):
        return _hannan_rissanen(y, u, orders.na, orders.nb, orders.nc, orders.nk)


def _oe_init(u, y, nb, nf, nk):
    """ARX estimate of ``F y = B u`` followed by one instrumental-variable step."""
    phi = regressors(u, y, nf, nb, nk)
    theta = _ls(phi, y)
    f = stabilize(np.concatenate([[1.0], theta[:nf]]))
    b = np.concatenate([np.zeros(nk), theta[nf:]])
    x = lfilter(b, f, u)  # noise-free instrument
    z = regressors(u, x, nf, nb, nk)
    try:
        theta_iv = np.linalg.solve(z.T @ phi, z.T @ y)
        if np.all(np.isfinite(theta_iv)):
            theta = theta_iv
    except np.linalg.LinAlgError:
        pass
    return theta[nf:], theta[:nf]


class OE(_PEMEstimator):
    """Output-error model ``y(t) = B(q)/F(q) u(t-nk) + e(t)``, Eq. (3.17).

    Parameters
    ----------
    nb, nf : int
        Orders of ``B`` and ``F``.
    nk : int, default 1
        Input delay.
    n_starts, random_state
        As for :class:`ARMAX`; the first start is an ARX/IV estimate.

    Examples
    --------
    >>> import numpy as np
    >>> from scipy.signal import lfilter
    >>> u = np.random.default_rng(0).standard_normal(300)
    >>> y = lfilter([0, 1.0], [1, -0.8], u)
    >>> m = OE(nb=1, nf=1).fit(u, y)
    >>> np.round(m.f_, 6).tolist(), np.round(m.b_, 6).tolist()
    ([1.0, -0.8], [0.0, 1.0])
    """

    model_name = "oe"

    def __init__(self, nb=2, nf=2, nk=1, n_starts=4, random_state=0):
        self.nb, self.nf, self.nk = nb, nf, nk
        self.n_starts = n_starts
        self.random_state = random_state

    def _orders(self):
        return Orders(nb=self.nb, nf=self.nf, nk=self.nk)

    def _init_theta(self, orders, u, y):
        b, f = _oe_init(u, y, orders.nb, orders.nf, orders.nk)
        return np.concatenate([b, f])


class BJ(_PEMEstimator):
    """Box-Jenkins model ``y(t) = B/F u(t-nk) + C/D e(t)``, Eq. (3.14).

    Parameters
    ----------
    nb, nc, nd, nf : int
        Orders of ``B``, ``C``, ``D`` and ``F``.
    nk : int, default 1
        Input delay.
    n_starts, random_state
        As for :class:`ARMAX`; the first start is an OE/IV estimate of ``B/F``
        and a Hannan-Rissanen ARMA fit of its residual.
    """

    model_name = "bj"

    def __init__(self, nb=2, nc=2, nd=2, nf=2, nk=1, n_starts=4, random_state=0):
        self.nb, self.nc, self.nd, self.nf, self.nk = nb, nc, nd, nf, nk
        self.n_starts = n_starts
        self.random_state = random_state

    def _orders(self):
        return Orders(nb=self.nb, nc=self.nc, nd=self.nd, nf=self.nf, nk=self.nk)

    def _init_theta(self, orders, u, y):
        oe = OE(nb=orders.nb, nf=orders.nf, nk=orders.nk, n_starts=1).fit(u, y)
        v = y - oe.simulate(u)
        if orders.nc or orders.nd:
            # ARMA(nd, nc) of the residual: D v = C e, an ARMAX without input.
            arma = _hannan_rissanen(v, np.zeros_like(v), orders.nd, 0, orders.nc, 1)
            d, c = arma[: orders.nd], arma[orders.nd :]
        else:
            d = c = np.zeros(0)
        return np.concatenate([oe.b_[orders.nk :], c, d, oe.f_[1:]])
