"""Base class of the polynomial-model estimators."""

from __future__ import annotations

import numpy as np

from .._validation import check_is_fitted, check_order, check_random_state
from ._polynomial import ModelSamples, Orders, _LinearModelMixin

__all__ = ["PolynomialEstimator", "psd_factor", "sample_gaussian"]


def psd_factor(cov) -> np.ndarray:
    """A factor ``L`` with ``L L^T = cov`` for a symmetric PSD matrix (possibly singular).

    Uses the eigendecomposition, so a rank-deficient matrix (a kernel with ``beta``
    near 1, entries ``beta^k`` that underflow, a degenerate posterior) needs no jitter.
    """
    cov = np.asarray(cov, dtype=float)
    w, v = np.linalg.eigh(0.5 * (cov + cov.T))
    return v * np.sqrt(np.clip(w, 0.0, None))


def sample_gaussian(mean, cov, size: int, random_state=None) -> np.ndarray:
    """Draw ``size`` samples of ``N(mean, cov)`` through a symmetric square root of ``cov``.

    :func:`psd_factor` tolerates a singular (semi-definite) covariance, unlike a
    Cholesky factor, so no jitter is needed.
    """
    rng = check_random_state(random_state)
    mean = np.asarray(mean, dtype=float)
    z = rng.standard_normal((int(size), mean.size))
    return mean + z @ psd_factor(cov).T


def clone(estimator, **params):
    """A new, unfitted estimator with ``estimator``'s parameters (``params`` override some)."""
    return type(estimator)(**{**estimator.get_params(), **params})


class PolynomialEstimator(_LinearModelMixin):
    """Common machinery of FIR/ARX/ARMAX/OE/BJ estimators (scikit-learn style).

    Learned attributes (after ``fit``): ``parameters_``, ``covariance_``,
    ``noise_variance_``, ``output_noise_variance_``, ``effective_parameters_``,
    ``unbiased_output_noise_variance_``, ``hyperparameters_``, ``log_marginal_likelihood_``,
    ``n_samples_``, and the polynomials ``a_``, ``b_``, ``c_``, ``d_``, ``f_``.

    ``output_noise_variance_`` is the mean square of the simulation residual of the fitted
    model on its own records (each run from rest). A fit adapts to the noise it sees, so that
    in-sample residual is smaller than the output noise by about the share of the samples the fit
    spends: ``unbiased_output_noise_variance_`` divides its sum of squares by ``n -
    effective_parameters_`` instead of ``n``, with ``effective_parameters_`` the trace of the fit's
    hat matrix (the number of parameters for least squares and PEM, fewer for a regularised fit).
    """

    model_name = "polynomial"
    dt = 1.0

    # --- structure -----------------------------------------------------------------
    def _orders(self) -> Orders:  # pragma: no cover - abstract
        raise NotImplementedError

    def _validated_orders(self) -> Orders:
        o = self._orders()
        for key, val in o.as_dict().items():
            check_order(val, key, minimum=0)
        return o

    @property
    def orders_(self) -> Orders:
        check_is_fitted(self)
        return self._fitted_orders

    def _polynomials(self):
        check_is_fitted(self)
        return {k: getattr(self, k + "_") for k in ("a", "b", "c", "d", "f")}

    def _finish(self, orders: Orders, theta, cov, noise_variance, u, y, *, hyper=None, lml=None,
                effective_parameters=None):
        """Store the learned attributes common to every estimator (``effective_parameters``: the
        trace of the fit's hat matrix; default the number of parameters)."""
        self._fitted_orders = orders
        self.parameters_ = np.asarray(theta, dtype=float)
        self.covariance_ = np.asarray(cov, dtype=float)
        self.noise_variance_ = float(noise_variance)
        self.hyperparameters_ = dict(hyper or {})
        self.log_marginal_likelihood_ = None if lml is None else float(lml)
        records = list(zip(u, y)) if isinstance(u, (list, tuple)) else [(u, y)]
        self.n_samples_ = int(sum(r[0].size for r in records))
        for key, val in orders.unpack(self.parameters_).items():
            setattr(self, key + "_", val)
        # each record is simulated from rest, as it was run
        sq = sum(float(np.sum((yi - self.simulate(ui)) ** 2)) for ui, yi in records)
        self.output_noise_variance_ = sq / self.n_samples_
        p = float(orders.n_params if effective_parameters is None else effective_parameters)
        self.effective_parameters_ = p
        self.unbiased_output_noise_variance_ = sq / max(self.n_samples_ - p, 1.0)
        return self

    # --- posterior sampling, Eq. (5.10) ------------------------------------------------
    def sample(self, size: int = 1, random_state=None) -> ModelSamples:
        """Draw ``size`` model realisations ``h ~ N(parameters_, covariance_)``.

        Unstable realisations are kept; see :attr:`ModelSamples.unstable_fraction`.
        """
        check_is_fitted(self)
        size = check_order(size, "size", minimum=1)
        theta = sample_gaussian(self.parameters_, self.covariance_, size, random_state)
        return ModelSamples(theta, self._fitted_orders, self.noise_variance_)

    def sample_impulse_responses(self, size: int = 1, n: int = 100, random_state=None) -> np.ndarray:
        """Impulse responses (``size x n``) of models sampled from the posterior."""
        return self.sample(size, random_state).impulse_responses(n)

    def unstable_fraction(self, size: int = 1000, random_state=None) -> float:
        """Fraction of ``size`` posterior samples whose input-to-output model is unstable."""
        return self.sample(size, random_state).unstable_fraction

    # --- reporting ---------------------------------------------------------------------
    def to_dict(self, n_impulse: int = 100) -> dict:
        """JSON-serialisable summary of the fitted model."""
        check_is_fitted(self)
        o = self._fitted_orders
        out = {
            "model": self.model_name,
            "kernel": getattr(self, "kernel_name_", "none"),
            "orders": o.as_dict(),
            "n_samples": self.n_samples_,
            "impulse_response": self.impulse_response(n_impulse).tolist(),
            "noise_variance": self.noise_variance_,
            "output_noise_variance": self.output_noise_variance_,
            "unbiased_output_noise_variance": self.unbiased_output_noise_variance_,
            "effective_parameters": self.effective_parameters_,
            "hyperparameters": self.hyperparameters_,
            "log_marginal_likelihood": self.log_marginal_likelihood_,
            "parameters": self.parameters_.tolist(),
            "covariance": self.covariance_.tolist(),
            "dt": self.dt,
            "warnings": list(getattr(self, "warnings_", [])),
        }
        for key in ("a", "b", "c", "d", "f"):
            if key == "b" or getattr(o, "n" + key) > 0:
                out[key] = getattr(self, key + "_").tolist()
        return out

    def __repr__(self) -> str:
        params = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"{type(self).__name__}({params})"

    def get_params(self) -> dict:
        import inspect

        sig = inspect.signature(type(self).__init__)
        return {k: getattr(self, k) for k in sig.parameters if k != "self"}
