"""The fusion GP over theta, Sec. 5.3: one Gaussian process fitted to model-based
and model-free points, each with its own noise variance; ``theta*`` is the
minimiser of its posterior mean over ``Theta``.

Built on BoTorch's ``SingleTaskGP`` with fixed per-point noise (``train_Yvar``).
The prior mean is handled by fitting the GP (zero mean) to the residuals
``y - m(theta)``, which is exactly a GP with prior mean ``m``:
a high constant (the thesis) or the model-based cost curve.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from .errors import MixtuneError
from .optim import fit_seeded, local_optima

__all__ = ["FusionGP", "GPDesign", "THESIS_DESIGN", "LOG_DESIGN", "log_variance"]


def log_variance(mean, var) -> np.ndarray:
    """Variance of ``log J`` of estimates with ``mean`` and ``var`` (delta method: ``var / mean^2``).

    A variance that is itself not finite (a query or a sampled model whose loop diverged, whose
    window sums overflowed) says only that the cost is uncertain by a large factor: it is given
    the largest finite relative variance of the others, and at least 1 (an e-fold), so that it
    neither breaks the GP's covariance nor is taken for an exact observation."""
    mean, var = np.asarray(mean, dtype=float), np.asarray(var, dtype=float)
    with np.errstate(invalid="ignore", over="ignore"):
        rel = var / mean**2  # a finite variance over a square that overflowed: 0, as it should be
    ok = np.isfinite(rel) & (rel >= 0)
    if ok.all():
        return rel
    fill = max(float(rel[ok].max()) if ok.any() else 0.0, 1.0)
    return np.where(ok, rel, fill)


@dataclass(frozen=True)
class GPDesign:
    """Design choices of the fusion GP.

    Attributes
    ----------
    warp : {'none', 'log'}
        ``'log'`` fits ``log J`` with variances propagated by the delta method
        (``Var[log J] ~ Var[J] / J^2``); ``theta*`` is then the minimiser of the
        posterior median of ``J``.
    prior_mean : {'high', 'model'} or float
        ``'high'``: a constant equal to the largest observed value (in the fitted
        scale), as in the thesis; ``'model'``: the model-based curve (natural
        cubic spline through the model-based points); a float: that constant
        (in the fitted scale).
    mf_variance : {'mean', 'thesis'}
        Which model-free reliability to use: the overlap-corrected variance of
        the mean, or the thesis's variance of the window sums, Eq. (5.36).
    var_floor : float
        Relative floor of the per-point variances (times the variance of the
        fitted values), e.g. for theta = 0 where every sampled model agrees.
    """

    warp: str = "log"
    prior_mean: object = "high"
    mf_variance: str = "mean"
    var_floor: float = 1e-6

    def __post_init__(self):
        if self.warp not in ("none", "log"):
            raise MixtuneError(f"warp={self.warp!r} must be 'none' or 'log'")
        if self.mf_variance not in ("mean", "thesis"):
            raise MixtuneError(f"mf_variance={self.mf_variance!r} must be 'mean' or 'thesis'")
        if not (self.prior_mean in ("high", "model") or isinstance(self.prior_mean, (int, float))):
            raise MixtuneError(f"prior_mean={self.prior_mean!r} must be 'high', 'model' or a number")


#: The thesis's plain design and the project's default.
THESIS_DESIGN = GPDesign(warp="none", prior_mean="high", mf_variance="thesis")
#: The log-warped design: ``log J`` with delta-method variances, a high constant prior mean and
#: the overlap-corrected model-free variance (the strategies' fusion and the d > 1 model curves).
LOG_DESIGN = GPDesign(warp="log", prior_mean="high", mf_variance="mean")


class FusionGP:
    """GP regression of the cost over ``Theta`` from points with per-point noise.

    Parameters
    ----------
    bounds : array_like, shape ``d x 2``
        The box ``Theta``; a pair ``(lo, hi)`` for scalar theta.
    design : GPDesign
    n_grid : int
        Points of the dense grid (1-D) or Sobol set (``d > 1``) used for ``argmin``.

    Attributes (after ``fit``)
    --------------------------
    theta_star_ : ndarray, ``d``
    model_ : botorch.models.SingleTaskGP
    fit_warning_ : str or None
        Why the hyperparameter fit did not converge (the prior-based hyperparameters are kept),
        or ``None``.
    """

    def __init__(self, bounds=(0.0, 0.5), design: GPDesign = GPDesign(), n_grid: int = 1001):
        self.bounds = bounds
        self.design = design
        self.n_grid = n_grid

    def _bounds(self):
        b = np.atleast_2d(np.asarray(self.bounds, dtype=float))
        if b.shape[-1] != 2 or np.any(b[:, 1] <= b[:, 0]) or not np.all(np.isfinite(b)):
            raise MixtuneError(f"bounds={self.bounds!r} must be (lo, hi) pairs with lo < hi")
        return b

    def _warp(self, y, var):
        if self.design.warp == "log":
            if np.any(y <= 0):
                raise MixtuneError("the log-warped fit needs positive costs; use warp='none' for signed costs")
            return np.log(y), log_variance(y, var)
        return y, var

    def fit(self, theta, y, var, prior_points=None):
        """Fit to points ``theta`` (``n x d``), values ``y`` and noise variances ``var``.

        ``prior_points``: ``(theta_grid, values)`` of the model-based curve, used
        when ``design.prior_mean == 'model'``.
        """
        import torch
        from botorch.exceptions.warnings import InputDataWarning
        from botorch.models import SingleTaskGP
        from gpytorch.means import ZeroMean

        b = self._bounds()
        theta = np.asarray(theta, dtype=float).reshape(-1, b.shape[0])
        y = np.asarray(y, dtype=float).ravel()
        var = np.asarray(var, dtype=float).ravel()
        if not (theta.shape[0] == y.size == var.size) or y.size == 0:
            raise MixtuneError(f"theta, y and var must have the same non-zero length, got {theta.shape[0]}, {y.size}, {var.size}")
        # a variance that overflowed (the returns of loops that diverged) is what the log warp's
        # log_variance takes care of; on the raw scale it has no meaning
        finite_var = self.design.warp == "log" or np.all(np.isfinite(var))
        if not (np.all(np.isfinite(y)) and finite_var and np.all(np.isfinite(theta))):
            raise MixtuneError("the GP training points contain NaN/inf; drop or fix them first")
        if np.any(var < 0):
            raise MixtuneError("noise variances must be >= 0")
        yf, vf = self._warp(y, var)
        d = self.design
        self._prior = self._prior_function(yf, prior_points)
        resid = yf - self._prior(theta)
        scale = float(np.std(resid)) if resid.size > 1 and np.std(resid) > 0 else max(abs(float(resid[0])), 1.0)
        self._scale = scale
        vs = np.maximum(vf / scale**2, d.var_floor)
        self._x = (theta - b[:, 0]) / (b[:, 1] - b[:, 0])
        tx = torch.tensor(self._x, dtype=torch.float64)
        ty = torch.tensor(resid / scale, dtype=torch.float64).unsqueeze(-1)
        tv = torch.tensor(vs, dtype=torch.float64).unsqueeze(-1)
        with warnings.catch_warnings():
            # the residuals are deliberately not centred: the prior mean is part of the design
            warnings.simplefilter("ignore", InputDataWarning)
            gp = SingleTaskGP(tx, ty, tv, mean_module=ZeroMean(), outcome_transform=None)
        self.fit_warning_ = fit_seeded(gp)
        gp.eval()
        self.model_ = gp
        grid = self._candidates(b)
        mean, _ = self.predict(grid, warped=True)
        self.theta_star_ = grid[int(np.argmin(mean))]
        if b.shape[0] > 1 and self.design.prior_mean != "model":
            self.theta_star_ = self._refine_argmin(b, grid, mean)
        return self

    def _refine_argmin(self, b, grid, mean, n_starts: int = 5):
        """For d > 1, the minimiser of the posterior mean by BoTorch's ``optimize_acqf`` (L-BFGS-B in
        the box) from the best ``n_starts`` candidates: a Sobol set alone pins ``theta*`` to its points.
        The prior mean is constant here, so the GP's own posterior mean has the same minimiser."""
        from botorch.acquisition import PosteriorMean

        starts = grid[np.argsort(mean)[:n_starts]]
        x, vals = local_optima(PosteriorMean(self.model_, maximize=False), (starts - b[:, 0]) / (b[:, 1] - b[:, 0]))
        theta = b[:, 0] + x[int(np.argmax(vals))] * (b[:, 1] - b[:, 0])
        refined, _ = self.predict(theta[None, :], warped=True)
        return theta if refined[0] <= mean.min() else grid[int(np.argmin(mean))]

    def _prior_function(self, yf, prior_points):
        pm = self.design.prior_mean
        if pm == "high":
            c = float(np.max(yf))
            return lambda th: np.full(np.shape(th)[0], c)
        if pm == "model":
            if prior_points is None:
                raise MixtuneError("prior_mean='model' needs the model-based curve: pass prior_points=(theta, J_mb)")
            gx = np.asarray(prior_points[0], dtype=float).ravel()
            gy, _ = self._warp(np.asarray(prior_points[1], dtype=float).ravel(), np.zeros(gx.size))
            order = np.argsort(gx)
            if gx.size < 3:
                return lambda th: np.interp(np.asarray(th)[:, 0], gx[order], gy[order])
            from scipy.interpolate import CubicSpline

            # a smooth interpolant: a piecewise-linear prior would pin the minimiser to a grid node
            spline = CubicSpline(gx[order], gy[order], bc_type="natural")
            lo, hi = gx[order][0], gx[order][-1]
            return lambda th: spline(np.clip(np.asarray(th)[:, 0], lo, hi))
        c = float(pm)
        return lambda th: np.full(np.shape(th)[0], c)

    def _candidates(self, b):
        if b.shape[0] == 1:
            return np.linspace(b[0, 0], b[0, 1], int(self.n_grid))[:, None]
        from scipy.stats import qmc

        # a Sobol design of 2^m >= n_grid points (its balance properties need a power of 2)
        pts = qmc.Sobol(b.shape[0], seed=0).random_base2(int(np.ceil(np.log2(max(int(self.n_grid), 2)))))
        return b[:, 0] + pts * (b[:, 1] - b[:, 0])

    def predict(self, theta, warped: bool = False):
        """Posterior mean and variance at ``theta`` (``n x d``).

        In the fitted scale if ``warped`` (``log J`` for the log design), else in
        cost units (for the log design: the posterior median ``exp(mean)`` and the
        log-normal variance).
        """
        import torch

        b = self._bounds()
        theta = np.asarray(theta, dtype=float).reshape(-1, b.shape[0])
        x = (theta - b[:, 0]) / (b[:, 1] - b[:, 0])
        with torch.no_grad():
            post = self.model_.posterior(torch.tensor(x, dtype=torch.float64))
            m = post.mean.squeeze(-1).numpy() * self._scale + self._prior(theta)
            v = post.variance.squeeze(-1).numpy() * self._scale**2
        if warped or self.design.warp == "none":
            return m, v
        return np.exp(m), (np.exp(v) - 1.0) * np.exp(2 * m + v)
