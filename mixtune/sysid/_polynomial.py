"""Polynomial (transfer-function) models ``A y = B/F u + C/D e``.

Every model structure of Eqs. (3.14)-(3.22) is a special case of the general
form (Ljung's notation)

    A(q) y(t) = B(q)/F(q) u(t) + C(q)/D(q) e(t),

with ``A, C, D, F`` monic polynomials in ``q^-1`` and the input delay ``nk``
stored as leading zeros of ``B``. This module holds what all structures share:
the parameter layout, the input-to-output impulse response, simulation, the
one-step predictor, stability checks, batched model samples and conversion to
and from :class:`control.TransferFunction`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validation import check_io, check_signal
from ..errors import MixtuneError

__all__ = [
    "Orders",
    "PolynomialModel",
    "ModelSamples",
    "batched_polymul",
    "batched_lfilter",
    "batched_is_stable",
    "from_transfer_function",
]


@dataclass(frozen=True)
class Orders:
    """Orders of the general structure; ``nb`` counts free ``B`` coefficients.

    The parameter vector is laid out as ``[a_1..a_na, b_0..b_{nb-1}, c_1..c_nc,
    d_1..d_nd, f_1..f_nf]`` (the ``B`` coefficients multiply ``u(t-nk-k)``).
    """

    na: int = 0
    nb: int = 0
    nc: int = 0
    nd: int = 0
    nf: int = 0
    nk: int = 1

    @property
    def n_params(self) -> int:
        return self.na + self.nb + self.nc + self.nd + self.nf

    def slices(self) -> dict[str, slice]:
        out, start = {}, 0
        for key in ("a", "b", "c", "d", "f"):
            n = getattr(self, "n" + key)
            out[key] = slice(start, start + n)
            start += n
        return out

    def unpack(self, theta) -> dict[str, np.ndarray]:
        """Polynomials from parameter vectors ``theta`` (shape ``... x n_params``)."""
        theta = np.asarray(theta, dtype=float)
        batch = theta.shape[:-1]
        sl = self.slices()
        one = np.ones(batch + (1,))
        polys = {}
        for key in ("a", "c", "d", "f"):
            polys[key] = np.concatenate([one, theta[..., sl[key]]], axis=-1)
        polys["b"] = np.concatenate([np.zeros(batch + (self.nk,)), theta[..., sl["b"]]], axis=-1)
        return polys

    def as_dict(self) -> dict[str, int]:
        return {k: getattr(self, k) for k in ("na", "nb", "nc", "nd", "nf", "nk")}


def batched_polymul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Product of polynomials in ``q^-1`` along the last axis (batched convolution)."""
    p = np.asarray(p, dtype=float)
    q = np.asarray(q, dtype=float)
    batch = np.broadcast_shapes(p.shape[:-1], q.shape[:-1])
    out = np.zeros(batch + (p.shape[-1] + q.shape[-1] - 1,))
    for k in range(q.shape[-1]):
        out[..., k : k + p.shape[-1]] += p * q[..., k : k + 1]
    return out


def lfilter(b, a, x):
    """:func:`scipy.signal.lfilter`, imported on first use (scipy.signal takes a second to import)."""
    from scipy.signal import lfilter as _lfilter

    return _lfilter(b, a, x)


def batched_lfilter(num: np.ndarray, den: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Filter ``x`` (``... x N``) by ``num/den`` (``... x m``), one filter per batch row.

    Zero initial conditions; ``den[..., 0]`` must be 1. The loop runs over time
    only, every operation is vectorised over the batch.
    """
    num = np.asarray(num, dtype=float)
    den = np.asarray(den, dtype=float)
    x = np.asarray(x, dtype=float)
    batch = np.broadcast_shapes(num.shape[:-1], den.shape[:-1], x.shape[:-1])
    n = x.shape[-1]
    nb, na = num.shape[-1], den.shape[-1]
    x = np.broadcast_to(x, batch + (n,))
    y = np.zeros(batch + (n,))
    for t in range(n):
        kb = min(nb, t + 1)
        acc = np.einsum("...k,...k->...", num[..., :kb], x[..., t::-1][..., :kb]) if kb else 0.0
        ka = min(na - 1, t)
        if ka > 0:
            acc = acc - np.einsum("...k,...k->...", den[..., 1 : ka + 1], y[..., t - 1 :: -1][..., :ka])
        y[..., t] = acc
    return y


def batched_is_stable(den: np.ndarray) -> np.ndarray:
    """Whether every root of the polynomials ``den`` (``... x m``, in ``z^-1``) lies in ``|z| < 1``.

    Schur-Cohn test by the Levinson step-down recursion: the polynomial is
    stable iff every reflection coefficient has modulus below one. ``O(m^2)``
    per polynomial and vectorised over the batch (no eigenvalue problem).
    """
    den = np.asarray(den, dtype=float)
    return stable_coefficient_major(np.moveaxis(den, -1, 0))


def stable_coefficient_major(coef: np.ndarray) -> np.ndarray:
    """:func:`batched_is_stable` for polynomials stored coefficient-major, ``m x ...``
    (each coefficient of every polynomial one contiguous slab, as the closed-loop
    simulation builds them)."""
    coef = np.asarray(coef, dtype=float)
    m = coef.shape[0] - 1
    flat = coef.reshape(m + 1, -1)
    stable = np.ones(flat.shape[1], dtype=bool)
    # blocks that stay in cache through the m steps of the recursion
    block = max(1, 2**16 // (m + 1))
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        for lo in range(0, flat.shape[1], block):
            a = flat[:, lo : lo + block] / flat[:1, lo : lo + block]
            st = stable[lo : lo + block]
            for i in range(m, 0, -1):
                k = a[i]
                st &= np.abs(k) < 1.0
                if i > 1:
                    inner = a[1:i]
                    a[1:i] = (inner - k * inner[::-1]) / (1.0 - k * k)
            st &= np.all(np.isfinite(flat[:, lo : lo + block]), axis=0)
    return stable.reshape(coef.shape[1:])


class _LinearModelMixin:
    """Methods shared by known models and fitted estimators.

    Subclasses provide ``_polynomials()`` returning ``dict(a, b, c, d, f)``,
    ``_noise_variance()`` and ``dt``.
    """

    dt = 1.0

    # -- input-to-output behaviour ---------------------------------------------------
    def input_polynomials(self) -> tuple[np.ndarray, np.ndarray]:
        """Numerator ``B`` and denominator ``A F`` of the input-to-output transfer function."""
        p = self._polynomials()
        return p["b"].copy(), np.convolve(p["a"], p["f"])

    def noise_polynomials(self) -> tuple[np.ndarray, np.ndarray]:
        """Numerator ``C`` and denominator ``A D`` of the noise-to-output transfer function."""
        p = self._polynomials()
        return p["c"].copy(), np.convolve(p["a"], p["d"])

    def impulse_response(self, n: int = 100) -> np.ndarray:
        """First ``n`` taps of the input-to-output impulse response (index 0 = lag 0)."""
        num, den = self.input_polynomials()
        imp = np.zeros(int(n))
        imp[0] = 1.0
        return lfilter(num, den, imp)

    def simulate(self, u) -> np.ndarray:
        """Noise-free output ``B/(A F) u`` from zero initial conditions."""
        u = check_signal(u, "u")
        num, den = self.input_polynomials()
        return lfilter(num, den, u)

    def predict(self, u, y) -> np.ndarray:
        """One-step-ahead prediction ``y_hat(t|t-1)``, Eq. (3.28), zero initial conditions.

        ``y_hat = (1 - D A / C) y + D B / (C F) u``.
        """
        u, y = check_io(u, y)
        p = self._polynomials()
        da = np.convolve(p["d"], p["a"])
        eps = lfilter(da, p["c"], y) - lfilter(np.convolve(p["d"], p["b"]), np.convolve(p["c"], p["f"]), u)
        return y - eps

    def poles(self) -> np.ndarray:
        """Poles of the input-to-output transfer function (roots of ``A F`` in ``z``)."""
        _, den = self.input_polynomials()
        return np.roots(den) if den.size > 1 else np.zeros(0)

    def is_stable(self) -> bool:
        """Whether the input-to-output transfer function is asymptotically stable."""
        poles = self.poles()
        return bool(poles.size == 0 or np.abs(poles).max() < 1.0)

    def to_transfer_function(self, *, noise: bool = False):
        """The input-to-output (or, with ``noise=True``, noise-to-output) model as a
        discrete-time :class:`control.TransferFunction` in ``z`` with sample time ``dt``."""
        import control

        num, den = self.noise_polynomials() if noise else self.input_polynomials()
        m = max(num.size, den.size)
        num = np.concatenate([num, np.zeros(m - num.size)])
        den = np.concatenate([den, np.zeros(m - den.size)])
        nz = np.flatnonzero(num)
        num = num[nz[0]:] if nz.size else np.zeros(1)
        return control.tf(num, den, self.dt)


class PolynomialModel(_LinearModelMixin):
    """A known model ``A y = B/F u + C/D e`` (coefficients of ``z^-k``).

    Parameters
    ----------
    a, b, c, d, f : array_like
        Polynomial coefficients of ``z^-k``; ``a, c, d, f`` must start with 1;
        the input delay is given by leading zeros of ``b``.
    noise_variance : float
        Variance of the white noise ``e``.
    dt : float
        Sample time.

    Examples
    --------
    >>> m = PolynomialModel(a=[1, -0.5], b=[0, 1])
    >>> m.impulse_response(4).tolist()
    [0.0, 1.0, 0.5, 0.25]
    """

    def __init__(self, a=(1.0,), b=(0.0,), c=(1.0,), d=(1.0,), f=(1.0,), noise_variance=0.0, dt=1.0):
        self.a = np.atleast_1d(np.asarray(a, dtype=float))
        self.b = np.atleast_1d(np.asarray(b, dtype=float))
        self.c = np.atleast_1d(np.asarray(c, dtype=float))
        self.d = np.atleast_1d(np.asarray(d, dtype=float))
        self.f = np.atleast_1d(np.asarray(f, dtype=float))
        for name in ("a", "c", "d", "f"):
            p = getattr(self, name)
            if not np.all(np.isfinite(p)) or p[0] == 0:
                raise MixtuneError(f"`{name}` must be finite with a non-zero leading coefficient")
            setattr(self, name, p / p[0])
        if not np.all(np.isfinite(self.b)):
            raise MixtuneError("`b` must be finite")
        self.noise_variance = float(noise_variance)
        if not np.isfinite(self.noise_variance) or self.noise_variance < 0:
            raise MixtuneError(f"noise_variance={noise_variance!r} must be a finite number >= 0")
        self.dt = dt

    def _polynomials(self):
        return {"a": self.a, "b": self.b, "c": self.c, "d": self.d, "f": self.f}

    def __repr__(self) -> str:
        return (
            f"PolynomialModel(a={self.a.tolist()}, b={self.b.tolist()}, "
            f"noise_variance={self.noise_variance})"
        )


def from_transfer_function(sys, noise_variance: float = 0.0) -> PolynomialModel:
    """Convert a SISO discrete-time :class:`control.TransferFunction` to an OE-form
    :class:`PolynomialModel` (``y = B/A u + e``, coefficients of ``z^-k``).

    Examples
    --------
    >>> import control
    >>> m = from_transfer_function(control.tf([1.0], [1.0, -0.5], 1.0))
    >>> m.b.tolist(), m.a.tolist()
    ([0.0, 1.0], [1.0, -0.5])
    """
    import control

    if not isinstance(sys, control.TransferFunction):
        raise TypeError(f"expected a control.TransferFunction, got {type(sys).__name__}")
    if sys.ninputs != 1 or sys.noutputs != 1:
        raise MixtuneError(
            f"only SISO transfer functions can be converted, got {sys.noutputs}x{sys.ninputs}; "
            "convert each channel separately"
        )
    if not sys.isdtime(strict=True):
        raise MixtuneError(
            "the transfer function is continuous-time; discretise it first "
            "(e.g. `sys.sample(dt)`)"
        )
    num = np.trim_zeros(np.atleast_1d(np.asarray(sys.num[0][0], dtype=float)), "f")
    den = np.trim_zeros(np.atleast_1d(np.asarray(sys.den[0][0], dtype=float)), "f")
    if num.size == 0:
        num = np.zeros(1)
    if num.size > den.size:
        raise MixtuneError("the transfer function is improper (more zeros than poles); it cannot be simulated")
    b = np.concatenate([np.zeros(den.size - num.size), num]) / den[0]
    a = den / den[0]
    dt = sys.dt if sys.dt is not True else 1.0
    return PolynomialModel(a=a, b=b, noise_variance=noise_variance, dt=dt)


@dataclass
class ModelSamples:
    """Model realisations ``h ~ N(h_hat, Sigma)`` drawn from an estimator's posterior, Eq. (5.10).

    Attributes
    ----------
    parameters : ndarray, shape ``(size, n_params)``
    orders : Orders
    noise_variance : float
        The estimator's noise variance (the same for every sample).
    """

    parameters: np.ndarray
    orders: Orders
    noise_variance: float = 0.0

    def __len__(self) -> int:
        return self.parameters.shape[0]

    @property
    def polynomials(self) -> dict[str, np.ndarray]:
        """``dict(a, b, c, d, f)`` of arrays of shape ``(size, degree+1)``."""
        return self.orders.unpack(self.parameters)

    def input_polynomials(self) -> tuple[np.ndarray, np.ndarray]:
        """Batched numerators ``B`` and denominators ``A F`` (each ``size x m``)."""
        p = self.polynomials
        return p["b"], batched_polymul(p["a"], p["f"])

    def impulse_responses(self, n: int = 100) -> np.ndarray:
        """Impulse responses of the sampled models, shape ``(size, n)``."""
        num, den = self.input_polynomials()
        imp = np.zeros(int(n))
        imp[0] = 1.0
        return batched_lfilter(num, den, imp)

    def simulate(self, u) -> np.ndarray:
        """Noise-free output ``B/(A F) u`` of every sampled model from rest, shape ``(size, N)``."""
        num, den = self.input_polynomials()
        return batched_lfilter(num, den, check_signal(u, "u"))

    @property
    def stable(self) -> np.ndarray:
        """Boolean mask of the samples whose input-to-output model is stable."""
        _, den = self.input_polynomials()
        return batched_is_stable(den)

    @property
    def unstable_fraction(self) -> float:
        """Fraction of sampled models with a pole on or outside the unit circle."""
        return float(1.0 - self.stable.mean()) if len(self) else 0.0
