"""Kernels for regularised impulse-response estimation, Eqs. (3.40)-(3.41).

Each kernel maps hyperparameters to a prior covariance ``K`` of the impulse
response (taps ``k = 1..n``). Hyperparameters are optimised in an unconstrained
space: ``log(lambda)``, ``logit(beta)`` and ``atanh(rho)``.
"""

from __future__ import annotations

import numpy as np
from scipy.special import expit, logit

from .._validation import check_positive
from ..errors import MixtuneError

__all__ = ["Kernel", "TC", "DC", "DI", "SS", "get_kernel", "KERNELS"]

_BETA_MIN, _BETA_MAX = 1e-6, 1.0 - 1e-9


class Kernel:
    """Base class: a parametric prior covariance for an impulse response."""

    name = "kernel"
    param_names: tuple[str, ...] = ("lambda", "beta")

    def matrix(self, n: int, params: dict) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def matrix_and_grads(self, n: int, params: dict) -> tuple[np.ndarray, list[np.ndarray] | None]:
        """``K`` and its derivatives with respect to the unconstrained coordinates
        (:meth:`to_unconstrained`), in that order; ``None`` for a kernel without them
        (the likelihood search then differences numerically)."""
        return self.matrix(n, params), None

    def validate(self, params: dict) -> dict:
        """Check that ``params`` holds valid hyperparameters; return them as floats."""
        missing = [p for p in self.param_names if p not in params]
        if missing:
            raise MixtuneError(f"{self.name.upper()} kernel needs hyperparameters {missing}")
        out = {"lambda": check_positive(params["lambda"], "lambda")}
        beta = check_positive(params["beta"], "beta")
        if beta >= 1:
            raise MixtuneError(f"`beta`={beta} must lie in (0, 1): it is the decay rate of the impulse response")
        out["beta"] = beta
        if "rho" in self.param_names:
            rho = float(params["rho"])
            if not -1 < rho < 1:
                raise MixtuneError(f"`rho`={rho} must lie in (-1, 1)")
            out["rho"] = rho
        return out

    # unconstrained <-> natural parameters
    def to_unconstrained(self, params: dict) -> np.ndarray:
        z = [np.log(params["lambda"]), logit(np.clip(params["beta"], _BETA_MIN, _BETA_MAX))]
        if "rho" in self.param_names:
            z.append(np.arctanh(np.clip(params["rho"], -0.999, 0.999)))
        return np.array(z)

    def from_unconstrained(self, z) -> dict:
        out = {"lambda": float(np.exp(z[0])), "beta": float(np.clip(expit(z[1]), _BETA_MIN, _BETA_MAX))}
        if "rho" in self.param_names:
            out["rho"] = float(np.tanh(z[2]))
        return out

    def starts(self, scale: float) -> list[dict]:
        """Initial points of the multi-start likelihood search."""
        out = []
        # up to 0.995: a slow pole (|z| = 0.98) puts the best ridge there, apart from the others
        for beta in (0.5, 0.8, 0.9, 0.97, 0.99, 0.995):
            p = {"lambda": scale, "beta": beta}
            if "rho" in self.param_names:
                for rho in (0.0, 0.6, 0.95):
                    out.append({**p, "rho": rho})
            else:
                out.append(p)
        return out

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


def _idx(n):
    return np.arange(1, n + 1, dtype=float)


class TC(Kernel):
    """Tuned-correlated kernel ``K_ij = lambda * min(beta^i, beta^j)``, Eq. (3.41).

    Examples
    --------
    >>> TC().matrix(2, {"lambda": 1.0, "beta": 0.5}).tolist()
    [[0.5, 0.25], [0.25, 0.25]]
    """

    name = "tc"

    def matrix(self, n, params):
        bk = params["beta"] ** _idx(n)
        return params["lambda"] * np.minimum.outer(bk, bk)

    def matrix_and_grads(self, n, params):
        k = self.matrix(n, params)
        idx = _idx(n)
        return k, [k, np.maximum.outer(idx, idx) * ((1.0 - params["beta"]) * k)]


class DI(Kernel):
    """Diagonal kernel ``K = lambda * diag(beta^k)``, Eq. (3.40)."""

    name = "di"

    def matrix(self, n, params):
        return np.diag(params["lambda"] * params["beta"] ** _idx(n))

    def matrix_and_grads(self, n, params):
        k = self.matrix(n, params)
        return k, [k, k * ((1.0 - params["beta"]) * _idx(n))]


class DC(Kernel):
    """Diagonal/correlated kernel ``K_ij = lambda * beta^((i+j)/2) * rho^|i-j|``."""

    name = "dc"
    param_names = ("lambda", "beta", "rho")

    def matrix(self, n, params):
        return self.matrix_and_grads(n, params)[0]

    def matrix_and_grads(self, n, params):
        k = _idx(n)
        rho = params["rho"]
        half = np.add.outer(k, k) / 2.0
        lag = np.abs(np.subtract.outer(k, k))
        base = params["lambda"] * params["beta"] ** half
        mat = base * rho**lag
        # d rho^lag / d atanh(rho) = lag rho^(lag - 1) (1 - rho^2); zero on the diagonal
        drho = np.where(lag > 0, lag * rho ** np.maximum(lag - 1.0, 0.0), 0.0) * (1.0 - rho**2) * base
        return mat, [mat, half * ((1.0 - params["beta"]) * mat), drho]


class SS(Kernel):
    """Second-order stable-spline kernel
    ``K_ij = lambda * (beta^(i+j+max(i,j))/2 - beta^(3 max(i,j))/6)``."""

    name = "ss"

    def matrix(self, n, params):
        k = _idx(n)
        b = params["beta"]
        mx = np.maximum.outer(k, k)
        return params["lambda"] * (b ** (np.add.outer(k, k) + mx) / 2.0 - b ** (3 * mx) / 6.0)

    def matrix_and_grads(self, n, params):
        k = _idx(n)
        b, lam = params["beta"], params["lambda"]
        mx = np.maximum.outer(k, k)
        e1 = np.add.outer(k, k) + mx
        p1, p3 = b**e1, b ** (3 * mx)
        mat = lam * (p1 / 2.0 - p3 / 6.0)
        # d/d logit(beta) = beta (1 - beta) d/d beta
        dz = lam * (1.0 - b) * (e1 * p1 / 2.0 - mx * p3 / 2.0)
        return mat, [mat, dz]


KERNELS = {"tc": TC, "dc": DC, "di": DI, "ss": SS}


def get_kernel(kernel) -> Kernel | None:
    """Resolve a kernel given by name (``'tc'``, ``'dc'``, ``'di'``, ``'ss'``, ``None``/``'none'``)."""
    if kernel is None or isinstance(kernel, Kernel):
        return kernel
    if isinstance(kernel, str):
        key = kernel.lower()
        if key == "none":
            return None
        if key in KERNELS:
            return KERNELS[key]()
    raise MixtuneError(
        f"unknown kernel {kernel!r}; choose one of 'tc', 'dc', 'di', 'ss' or 'none' (plain least squares)"
    )
