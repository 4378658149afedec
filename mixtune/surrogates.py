"""Surrogates of the plant's cost over theta that learn how far to trust the model.

Every surrogate predicts ``log J_plant(theta)`` (mean and variance) from two
sources: the model-based cost curve (Monte Carlo over sampled models, dense in
``Theta``) and the model-free estimates of the plant queries, each with its
variance. They differ in how the model enters:

``data``
    The thesis's fusion (:class:`~mixtune.fusion.FusionGP`): the model-based
    points are data about the plant, as precise as their Monte Carlo variance.
``discrepancy``
    The model curve is the prior mean, a GP on the discrepancy
    ``log J_plant - log J_model`` (a constant offset plus a smooth term) is
    learned from the plant queries alone.
``cokriging``
    Autoregressive co-kriging (Kennedy & O'Hagan 2000) in log scale:
    ``log J_plant = rho * log J_model + c + delta(theta)``, with ``rho``, ``c``
    and the GP ``delta`` learned from the queries (MAP, priors centred on
    ``rho = 1, c = 0``); ``rho -> 0`` discounts the model.
``two-task``
    BoTorch's :class:`~botorch.models.MultiTaskGP` (intrinsic coregionalisation,
    as in Marco et al. 2017 for simulator + plant): model points and queries are
    two correlated outputs with a learned correlation.
``posterior``
    The model posterior itself conditioned on the queries: prior mean the
    model-based curve, prior covariance that of the sampled models' curves (their
    errors are correlated across theta), plus a small out-of-model discrepancy.

:func:`select` picks among them by the prequential (one-step-ahead) log
predictive density of the plant queries: each query is scored under the
surrogate fitted to the model curve and the queries before it, so a model that
the plant contradicts loses, and a surrogate that over-fits a few queries does
not gain. All are BoTorch models, so BoTorch's acquisition functions apply.
"""

from __future__ import annotations

import functools
import math
import warnings
from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np

from .errors import MixtuneError
from .fusion import LOG_DESIGN, FusionGP, GPDesign, log_variance
from .optim import fit_seeded as _fit

__all__ = ["SourceData", "CostModel", "Surrogate", "SURROGATES", "fit_surrogate", "select", "prequential_score", "calibration", "model_check"]

#: Names of the surrogates :func:`fit_surrogate` knows.
SURROGATES = ("data", "posterior", "discrepancy", "cokriging", "two-task")

#: Prior sd of the out-of-model discrepancy of the ``posterior`` surrogate (log J): small,
#: it is the surrogate that believes the model's structure.
POSTERIOR_DISCREPANCY_SD = 0.02


#: Prior sd of the discrepancy ``log J_plant - log J_model`` of a model that reproduces its data.
DISCREPANCY_SD = 0.4
#: How much each unit of misfit widens it (the level of the discrepancy is learned apart, by
#: the mean's constant ``c``: a model whose cost is off by a constant factor still knows where
#: the optimum is). Chosen on pilot runs of the ARX(2,2) mismatch case among 0.25, 0.5 and 1.0.
MISFIT_GAIN = 0.5
#: The misfit beyond which a model counts as no better than useless in that prior (sd 5.4 in
#: log J: a factor of about 200 in cost). A model whose own simulation diverges has a misfit of
#: 1e16 and more; uncapped, that prior's variance swamps the queries' noise in floating point
#: and the GP's covariance is no longer positive definite.
MISFIT_CAP = 10.0


@dataclass(frozen=True)
class SourceData:
    """Both sources in log scale, theta in a ``d x 2`` box.

    ``mb_theta`` (``K x d``), ``mb_log`` and ``mb_var`` (``K``): the model-based
    curve; ``q_theta`` (``n x d``), ``q_log``, ``q_var``: the plant queries in the
    order they were run. Variances are of ``log J`` (delta method).
    """

    box: np.ndarray
    mb_theta: np.ndarray | None
    mb_log: np.ndarray | None
    mb_var: np.ndarray | None
    q_theta: np.ndarray
    q_log: np.ndarray
    q_var: np.ndarray
    #: how badly the model reproduces its own identification data: the simulation
    #: residual's standard deviation over the output's (0 = perfect, 1 = useless).
    #: It widens the prior of the discrepancy: a model that cannot reproduce its
    #: data is not trusted in closed loop until the plant confirms it.
    misfit: float = 0.0
    #: ``log`` of every sampled model's return at ``mb_theta`` (``M x K``): the model
    #: posterior as a distribution over cost curves, for the ``posterior`` surrogate
    mb_samples: np.ndarray | None = None
    #: what is derived from the model curve alone (the smooth curve of ``d > 1``), shared by
    #: every :meth:`first` prefix and by whoever passes the same dict for the same curve
    memo: dict = field(default_factory=dict, compare=False, repr=False)

    @property
    def discrepancy_prior_sd(self) -> float:
        """Prior standard deviation of ``log J_plant - log J_model``: :data:`DISCREPANCY_SD` plus
        :data:`MISFIT_GAIN` x the misfit (at most :data:`MISFIT_CAP`)."""
        return DISCREPANCY_SD + MISFIT_GAIN * min(float(self.misfit), MISFIT_CAP)

    @classmethod
    def from_costs(cls, box, mb_theta, mb_mean, mb_var, q_theta, q_mean, q_var, misfit: float = 0.0,
                   mb_returns=None, memo: dict | None = None) -> "SourceData":
        box = np.atleast_2d(np.asarray(box, dtype=float))
        d = box.shape[0]

        def logs(mean, var):
            mean, var = np.asarray(mean, dtype=float).ravel(), np.asarray(var, dtype=float).ravel()
            if np.any(mean <= 0) or not np.all(np.isfinite(mean)):
                raise MixtuneError("costs must be positive and finite to be fitted in log scale")
            return np.log(mean), log_variance(mean, var)

        mb = (None, None, None)
        if mb_theta is not None:
            ml, mv = logs(mb_mean, mb_var)
            mb = (np.asarray(mb_theta, dtype=float).reshape(-1, d), ml, mv)
        q_theta = np.asarray(q_theta, dtype=float).reshape(-1, d)
        ql, qv = logs(q_mean, q_var) if q_theta.shape[0] else (np.zeros(0), np.zeros(0))
        if not (np.isfinite(misfit) and misfit >= 0):
            raise MixtuneError(f"misfit={misfit} must be a non-negative number")
        samples = None
        if mb_returns is not None and mb_theta is not None:
            r = np.asarray(mb_returns, dtype=float)
            if r.ndim != 2 or r.shape[1] != mb[0].shape[0] or np.any(r <= 0) or not np.all(np.isfinite(r)):
                raise MixtuneError("mb_returns must be a positive finite M x K array, K = the model-based thetas")
            samples = np.log(r)
        return cls(box, *mb, q_theta, ql, qv, float(misfit), samples, {} if memo is None else memo)

    @property
    def n_queries(self) -> int:
        return int(self.q_theta.shape[0])

    def with_point(self, theta, log_cost: float, log_var: float) -> "SourceData":
        """The same data with one more query in front: a point whose cost is known without running
        it (:meth:`mixtune.evidence.ModelEvidence.known_cost`)."""
        theta = np.asarray(theta, dtype=float).reshape(1, self.box.shape[0])
        return replace(self, q_theta=np.concatenate([theta, self.q_theta]), q_log=np.r_[float(log_cost), self.q_log],
                       q_var=np.r_[float(log_var), self.q_var])

    def first(self, n: int) -> "SourceData":
        """The same model curve with only the first ``n`` queries."""
        return replace(self, q_theta=self.q_theta[:n], q_log=self.q_log[:n], q_var=self.q_var[:n])

    def unit(self, theta) -> np.ndarray:
        theta = np.asarray(theta, dtype=float).reshape(-1, self.box.shape[0])
        return (theta - self.box[:, 0]) / (self.box[:, 1] - self.box[:, 0])


class CostModel(Protocol):
    """What a fitted predictor of the plant's cost gives (:class:`Surrogate` and
    :class:`~mixtune.fusion.FusionGP` alike): ``predict(theta, warped)`` -- with ``warped`` the
    mean and variance in the fitted scale (``log J`` for a log-warped fit), else in cost units --
    its ``design`` (the warp) and ``fit_warning_``."""

    design: GPDesign
    fit_warning_: str | None

    def predict(self, theta, warped: bool = False) -> tuple[np.ndarray, np.ndarray]: ...


class Surrogate:
    """A fitted surrogate: ``predict_log(theta) -> (mean, var)`` of ``log J_plant``.

    ``model`` is a BoTorch model on the unit box whose outcome is
    ``(log J - offset) / scale``; :meth:`predict` undoes that. ``params`` holds
    the learned trust parameters (``rho``, ``c``, correlation) where they exist.
    """

    def __init__(self, name: str, data: SourceData, model, offset: float, scale: float, params: dict | None = None,
                 task: int | None = None):
        self.name, self.data, self.model = name, data, model
        self.offset, self.scale = float(offset), float(scale)
        self.params = {} if params is None else dict(params)
        self.task = task
        #: why the hyperparameter fit did not converge, or ``None``
        self.fit_warning_ = None

    def _x(self, theta):
        import torch

        x = torch.tensor(self.data.unit(theta), dtype=torch.float64)
        if self.task is not None:
            x = torch.cat([x, torch.full((x.shape[0], 1), float(self.task), dtype=torch.float64)], dim=-1)
        return x

    #: the surrogates fit ``log J`` (for code written against FusionGP)
    design = GPDesign(warp="log")

    def predict(self, theta, warped: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """As :meth:`FusionGP.predict`: ``log J`` mean and variance if ``warped``, else
        the posterior median ``exp(mean)`` and the log-normal variance."""
        m, v = self.predict_log(theta)
        if warped:
            return m, v
        return np.exp(m), (np.exp(v) - 1.0) * np.exp(2 * m + v)

    def _posterior(self, theta):
        """The BoTorch posterior at ``theta``; a covariance that floating point cannot factor is
        :class:`numpy.linalg.LinAlgError` (a failure on the data, as the study treats it)."""
        from linear_operator.utils.errors import NotPSDError

        try:
            return self.model.posterior(self._x(theta))
        except NotPSDError as exc:
            raise np.linalg.LinAlgError(f"the {self.name} surrogate's covariance is not positive definite "
                                        f"on these data ({exc})") from exc

    def predict_log(self, theta) -> tuple[np.ndarray, np.ndarray]:
        """Posterior mean and variance of ``log J_plant`` (latent, without query noise)."""
        import torch

        with torch.no_grad():
            post = self._posterior(theta)
            m = post.mean.reshape(-1).numpy() * self.scale + self.offset
            v = post.variance.reshape(-1).numpy() * self.scale**2
        return m, np.maximum(v, 0.0)

    def predict_log_joint(self, theta) -> tuple[np.ndarray, np.ndarray]:
        """Posterior mean and covariance matrix of ``log J_plant`` at the rows of ``theta``."""
        import torch

        with torch.no_grad():
            post = self._posterior(theta)
            m = post.mean.reshape(-1).numpy() * self.scale + self.offset
            c = post.mvn.covariance_matrix.numpy() * self.scale**2
        return m, c

    def discrepancy(self, theta) -> np.ndarray | None:
        """Predicted ``log J_plant - log J_model`` at ``theta`` (``None`` without a model curve)."""
        if self.data.mb_theta is None:
            return None
        theta = np.asarray(theta, dtype=float).reshape(-1, self.data.box.shape[0])
        return self.predict_log(theta)[0] - model_curve(self.data)(theta)

    def __repr__(self) -> str:
        p = ", ".join(f"{k}={v:.3g}" for k, v in self.params.items())
        return f"Surrogate({self.name!r}, n_queries={self.data.n_queries}{', ' + p if p else ''})"


# ----------------------------------------------------------------- building blocks
def model_curve(data: SourceData):
    """The model-based ``log J`` as a function of theta: piecewise linear on the
    (dense) model-based grid in 1-D, constant beyond its ends; for ``d > 1`` the
    posterior mean of a GP fitted to the model-based points with their Monte Carlo
    variances (:func:`smooth_curve`), smooth, so that an acquisition optimised by
    gradients does not see the facets of an interpolation on scattered points."""
    if data.box.shape[0] != 1:
        curve = smooth_curve(data)
        return lambda th: curve.numpy(data.unit(th))
    gx = data.mb_theta[:, 0]
    order = np.argsort(gx)
    gx, gy = gx[order], data.mb_log[order]
    return lambda th: np.interp(np.asarray(th, dtype=float).reshape(-1), gx, gy)


class _SmoothCurve:
    """``log J_model`` on the unit box for ``d > 1``: a fitted :class:`~mixtune.fusion.FusionGP`'s
    posterior mean, its hyperparameters frozen (a fixed function of ``x``, differentiable in ``x``)."""

    def __init__(self, data: SourceData):
        gp = FusionGP(data.box, GPDesign(warp="none", prior_mean="high", mf_variance="mean"), n_grid=4)
        gp.fit(data.mb_theta, data.mb_log, data.mb_var)
        for p in gp.model_.parameters():
            p.requires_grad_(False)
        self._model, self._scale = gp.model_, float(gp._scale)
        self._const = float(gp._prior(data.mb_theta[:1])[0])
        #: the fit's lengthscale on each axis of the unit box
        self.lengthscales = self._model.covar_module.lengthscale.detach().numpy().reshape(-1).astype(float)

    def torch(self, x):
        import warnings as _w

        from gpytorch.utils.warnings import GPInputWarning

        with _w.catch_warnings():
            _w.simplefilter("ignore", GPInputWarning)  # a candidate may be a model-based point itself
            return self._model.posterior(x).mean.squeeze(-1) * self._scale + self._const

    def numpy(self, x) -> np.ndarray:
        import torch

        with torch.no_grad():
            return self.torch(torch.as_tensor(np.asarray(x, dtype=float), dtype=torch.float64)).numpy().reshape(-1)


def smooth_curve(data: SourceData) -> _SmoothCurve:
    """The ``d > 1`` model curve of ``data`` (one fit per model-based curve, kept in ``data.memo``
    and reused by every surrogate fitted to it)."""
    key = ("smooth-curve", data.box.tobytes(), data.mb_theta.tobytes(), data.mb_log.tobytes(), data.mb_var.tobytes())
    if key not in data.memo:
        data.memo[key] = _SmoothCurve(data)
    return data.memo[key]


def _torch_interp(gx, table, x):
    """Rows of ``table`` (one per sorted node ``gx``) linearly interpolated at ``x[..., 0]``,
    constant beyond the ends (torch, differentiable in ``table``)."""
    import torch

    t = x[..., 0].clamp(gx[0], gx[-1])
    i = torch.searchsorted(gx, t.contiguous()).clamp(1, gx.numel() - 1)
    w = (t - gx[i - 1]) / (gx[i] - gx[i - 1])
    if table.dim() > 1:
        w = w.unsqueeze(-1)
    return table[i - 1] * (1 - w) + table[i] * w


def _model_mean_module(data: SourceData, offset: float, scale: float, learn_rho: bool, learn_c: bool = True):
    """A GPyTorch mean ``rho * m(x) + c`` (scaled units) with ``m`` the model curve on the unit box."""
    import torch
    from gpytorch.means import Mean
    from gpytorch.priors import NormalPrior

    if data.box.shape[0] == 1:
        gx = torch.tensor(data.unit(data.mb_theta)[:, 0], dtype=torch.float64)
        order = torch.argsort(gx)
        gx = gx[order]
        gy = torch.tensor((data.mb_log[order.numpy()] - offset) / scale, dtype=torch.float64)

        def curve(x):
            return _torch_interp(gx, gy, x)
    else:
        smooth = smooth_curve(data)

        def curve(x):
            return (smooth.torch(x) - offset) / scale

    class ModelMean(Mean):
        def __init__(self):
            super().__init__()
            self.register_parameter("c", torch.nn.Parameter(torch.zeros((), dtype=torch.float64),
                                                              requires_grad=learn_c))
            if learn_c:  # an unknown offset of the log cost (scaled units), most likely small
                self.register_prior("c_prior", NormalPrior(0.0, 1.0), "c")
            if learn_rho:
                self.register_parameter("rho", torch.nn.Parameter(torch.ones((), dtype=torch.float64)))
                self.register_prior("rho_prior", NormalPrior(1.0, 0.5), "rho")

        def curve(self, x):
            return curve(x)

        def forward(self, x):
            rho = self.rho if learn_rho else 1.0
            return rho * self.curve(x) + self.c

    return ModelMean()


def _discrepancy_sd(data: SourceData, centred: bool = False) -> float:
    """Amplitude of the discrepancy GP: the prior's (:attr:`SourceData.discrepancy_prior_sd`), or
    the root mean square of the discrepancies the queries show, when larger.

    ``centred=False`` (the acquisition's GP): the RMS about zero. A model the plant has already
    contradicted by more than the prior expected is not trusted to know where the optimum is
    either: the wider bound makes the acquisition look beyond the model's optimum (it lowered
    the cart-pole task's regret against the centred RMS).
    ``centred=True`` (the safety guard's GP, ``guard``): the RMS about the queries' mean. How
    far the cost may rise between and beyond the queries depends on how the discrepancy varies,
    not on its level, which the mean's constant learns; counting the level made a model whose
    cost is 4x too high (ARX(2,2)) confine the safe set to a few hundredths around each query.
    """
    sd = data.discrepancy_prior_sd
    if data.n_queries and data.mb_theta is not None:
        r = data.q_log - model_curve(data)(data.q_theta)
        if centred:
            r = r - r.mean()
        sd = max(sd, float(np.sqrt(np.mean(r**2))))
    return sd


#: Largest lengthscale of the safety guard's GP (unit box): the prior's median. Learned freely
#: from two or three queries that agree, it grows, and the safe set with it, up to where the
#: limit is crossed (the ARX(2,2) mismatch case). Capped, the guard may still learn that the
#: discrepancy varies faster.
GUARD_LENGTHSCALE = 0.25


def _discrepancy_kernel(sd: float, max_lengthscale: float | None = None, ratios=None):
    """Matern-5/2 with an outputscale whose prior has mean ``sd**2`` (log J units:
    ``sd = 0.3`` is a relative cost error of ~30 %); the lengthscale at most ``max_lengthscale``.

    ``ratios`` (``d > 1``): each axis's lengthscale relative to the one that is learned
    (:func:`lengthscale_ratios`); isotropic on the unit box without them."""
    from gpytorch.constraints import GreaterThan, Interval
    from gpytorch.kernels import ScaleKernel
    from gpytorch.priors import LogNormalPrior

    bound = GreaterThan(0.02) if max_lengthscale is None else Interval(0.02, max_lengthscale)
    base = _axis_scaled_matern()(ratios, nu=2.5, lengthscale_prior=LogNormalPrior(math.log(0.25), 0.75),
                                   lengthscale_constraint=bound)
    base.lengthscale = 0.25 if max_lengthscale is None else 0.9 * max_lengthscale
    k = ScaleKernel(base)
    k.outputscale = sd**2
    # the amplitude is not learned: from a handful of queries its MAP estimate collapses
    # whenever they agree with each other, and with it every incentive to explore
    k.raw_outputscale.requires_grad_(False)
    return k


@functools.cache
def _axis_scaled_matern():
    """The class of a Matern kernel with one learned lengthscale, times a fixed ratio per axis
    (built on first use: GPyTorch is imported lazily)."""
    import torch
    from gpytorch.kernels import MaternKernel

    class AxisScaledMatern(MaternKernel):
        def __init__(self, ratios=None, **kwargs):
            super().__init__(**kwargs)
            self.register_buffer("ratios", None if ratios is None else torch.as_tensor(ratios, dtype=torch.float64))

        def forward(self, x1, x2, **params):
            if self.ratios is not None:
                x1, x2 = x1 / self.ratios, x2 / self.ratios
            return super().forward(x1, x2, **params)

    return AxisScaledMatern


def lengthscale_ratios(data: SourceData) -> np.ndarray | None:
    """For ``d > 1``, the model curve's lengthscales on each axis over their geometric mean
    (:func:`smooth_curve`, fitted to hundreds of model-based points; ``None`` for ``d = 1``).

    From a handful of queries one lengthscale per axis is not identifiable, and one lengthscale
    on the unit box makes the discrepancy as smooth along a gain whose interesting range is a
    twentieth of its box as along one that matters over all of it. The discrepancy GPs assume
    instead that the model is wrong on the scale its cost varies: the ratios are the model's,
    the queries learn the common scale."""
    if data.box.shape[0] == 1 or data.mb_theta is None:
        return None
    ls = smooth_curve(data).lengthscales
    return ls / np.exp(np.mean(np.log(ls)))


def _scale(data: SourceData) -> tuple[float, float]:
    """Offset and scale of the log costs: the model curve's (or the queries') centre and spread."""
    ref = data.mb_log if data.mb_log is not None else data.q_log
    offset = float(np.median(ref))
    scale = float(np.std(ref)) if ref.size > 1 and np.std(ref) > 1e-9 else 1.0
    return offset, max(scale, 0.1)


# ------------------------------------------------------------------------ surrogates
def _fit_data(data: SourceData) -> Surrogate:
    th, y, v = [], [], []
    if data.mb_theta is not None:
        th, y, v = [data.mb_theta], [data.mb_log], [data.mb_var]
    th.append(data.q_theta), y.append(data.q_log), v.append(data.q_var)
    th, y, v = np.concatenate(th), np.concatenate(y), np.concatenate(v)
    if y.size == 0:
        raise MixtuneError("the 'data' surrogate needs model-based points or queries")
    # FusionGP takes costs; feed it exp(log) with the log variances mapped back (delta method)
    gp = FusionGP(data.box, LOG_DESIGN, n_grid=4)
    gp.fit(th, np.exp(y), v * np.exp(2 * y))
    # the BoTorch model's outcome is (log J - prior constant) / scale, as for the other surrogates
    return _FusionSurrogate(data, gp, offset=float(gp._prior(th[:1])[0]))


class _FusionSurrogate(Surrogate):
    """The ``data`` surrogate: the thesis's fusion GP, its predictions in log scale."""

    def __init__(self, data: SourceData, gp: FusionGP, offset: float):
        super().__init__("data", data, gp.model_, offset=offset, scale=gp._scale)
        self.gp = gp
        self.fit_warning_ = gp.fit_warning_

    def predict_log(self, theta) -> tuple[np.ndarray, np.ndarray]:
        m, v = self.gp.predict(theta, warped=True)
        return m, np.maximum(v, 0.0)


def _fit_model_prior(data: SourceData, learn_rho: bool, centred: bool = False) -> Surrogate:
    import torch
    from botorch.exceptions.warnings import InputDataWarning
    from botorch.models import SingleTaskGP

    if data.mb_theta is None:
        raise MixtuneError("the discrepancy and co-kriging surrogates need a model-based curve")
    # log units as they are: the discrepancy prior (sd ~ 0.3) is a relative cost error of ~30 %
    offset, scale = _scale(data)[0], 1.0
    name = "cokriging" if learn_rho else ("guard" if centred else "discrepancy")
    mean = _model_mean_module(data, offset, scale, learn_rho)
    if data.n_queries == 0:
        # no plant data yet: the prior (model curve + discrepancy prior), conditioned on nothing
        x = torch.zeros((0, data.box.shape[0]), dtype=torch.float64)
        y = torch.zeros((0, 1), dtype=torch.float64)
        v = torch.zeros((0, 1), dtype=torch.float64)
    else:
        x = torch.tensor(data.unit(data.q_theta), dtype=torch.float64)
        y = torch.tensor((data.q_log - offset) / scale, dtype=torch.float64).unsqueeze(-1)
        v = torch.tensor(np.maximum(data.q_var / scale**2, 1e-8), dtype=torch.float64).unsqueeze(-1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", InputDataWarning)
        covar = _discrepancy_kernel(_discrepancy_sd(data, centred), GUARD_LENGTHSCALE if centred else None,
                                    lengthscale_ratios(data))
        gp = SingleTaskGP(x, y, v, covar_module=covar, mean_module=mean, outcome_transform=None)
    warn = _fit(gp) if data.n_queries else None
    gp.eval()
    params = {"c": float(mean.c.detach()) * scale}
    if learn_rho:
        rho = float(mean.rho.detach())
        params["rho"] = rho
        # rho * ((m - o) / s) + c  ==  (rho m + (1 - rho) o + c s - o) / s: report c in log units of J
        params["c"] = float(mean.c.detach()) * scale + (1.0 - rho) * offset
    params["discrepancy_sd"] = float(np.sqrt(gp.covar_module.outputscale.detach())) * scale
    s = Surrogate(name, data, gp, offset, scale, params)
    s.fit_warning_ = warn
    return s


def _fit_two_task(data: SourceData) -> Surrogate:
    import torch
    from botorch.exceptions.warnings import InputDataWarning
    from botorch.models import MultiTaskGP

    if data.mb_theta is None:
        raise MixtuneError("the two-task surrogate needs a model-based curve")
    offset, scale = _scale(data)
    x = np.concatenate([data.unit(data.mb_theta), data.unit(data.q_theta)])
    task = np.concatenate([np.zeros(data.mb_theta.shape[0]), np.ones(data.n_queries)])
    y = (np.concatenate([data.mb_log, data.q_log]) - offset) / scale
    v = np.maximum(np.concatenate([data.mb_var, data.q_var]) / scale**2, 1e-6)
    tx = torch.tensor(np.column_stack([x, task]), dtype=torch.float64)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", InputDataWarning)
        gp = MultiTaskGP(tx, torch.tensor(y).unsqueeze(-1), task_feature=-1,
                         train_Yvar=torch.tensor(v).unsqueeze(-1), output_tasks=[1], rank=1,
                         outcome_transform=None, all_tasks=[0, 1])
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Sparse invariant checks")
        warn = _fit(gp)
    params = {}
    try:
        with torch.no_grad():
            index = [k for k in gp.covar_module.kernels if hasattr(k, "covar_factor")][0]
            B = index.covar_matrix.to_dense().numpy()
        params["correlation"] = float(B[0, 1] / np.sqrt(B[0, 0] * B[1, 1]))
    except (AttributeError, IndexError, RuntimeError):  # pragma: no cover - BoTorch internals moved
        params["correlation"] = float("nan")
    s = Surrogate("two-task", data, gp, offset, scale, params, task=1)
    s.fit_warning_ = warn
    return s


def _model_covariance(data: SourceData):
    """A GPyTorch kernel: the covariance of the sampled models' ``log J`` curves,
    ``k(x, x') = phi(x) . phi(x')`` with ``phi`` the centred curves (linearly interpolated)."""
    import torch
    from gpytorch.kernels import Kernel

    gx = torch.tensor(data.unit(data.mb_theta)[:, 0], dtype=torch.float64)
    order = torch.argsort(gx)
    z = data.mb_samples - data.mb_samples.mean(axis=0)
    z = torch.tensor(z[:, order.numpy()].T / np.sqrt(max(z.shape[0] - 1, 1)), dtype=torch.float64)  # K x M
    gx = gx[order]

    class ModelCovariance(Kernel):
        def features(self, x):
            return _torch_interp(gx, z, x)

        def forward(self, x1, x2, diag=False, **params):
            f1, f2 = self.features(x1), self.features(x2)
            if diag:
                return (f1 * f2).sum(-1)
            return f1 @ f2.transpose(-1, -2)

    return ModelCovariance()


def _fit_posterior(data: SourceData) -> Surrogate:
    """The model posterior conditioned on the plant queries: prior mean and covariance of
    ``log J`` from the sampled models' curves (their errors are correlated across theta,
    unlike independent noisy points), plus a small out-of-model discrepancy."""
    import torch
    from botorch.exceptions.warnings import InputDataWarning
    from botorch.models import SingleTaskGP

    if data.mb_samples is None:
        raise MixtuneError("the posterior surrogate needs the sampled models' returns (mb_returns)")
    if data.box.shape[0] != 1:
        raise MixtuneError("the posterior surrogate needs a scalar theta; for d > 1 use 'discrepancy' or 'cokriging'")
    # the mean is the log of the models' mean cost (what the plant's expected cost is
    # predicted to be), the covariance that of the models' log costs
    curve_data = data
    offset = float(np.median(data.mb_log))
    mean = _model_mean_module(curve_data, offset, 1.0, learn_rho=False, learn_c=False)
    covar = _model_covariance(data) + _discrepancy_kernel(POSTERIOR_DISCREPANCY_SD)
    x = torch.tensor(data.unit(data.q_theta), dtype=torch.float64)
    y = torch.tensor(data.q_log - offset, dtype=torch.float64).unsqueeze(-1)
    v = torch.tensor(np.maximum(data.q_var, 1e-8), dtype=torch.float64).unsqueeze(-1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", InputDataWarning)
        gp = SingleTaskGP(x, y, v, covar_module=covar, mean_module=mean, outcome_transform=None)
    warn = _fit(gp) if data.n_queries else None
    gp.eval()
    s = Surrogate("posterior", curve_data, gp, offset, 1.0)
    s.data = data
    s.fit_warning_ = warn
    return s


#: The fitters by name; ``guard`` is the safety guard of the safe strategy, not a candidate of the selection.
_FITTERS = {
    "data": _fit_data,
    "posterior": _fit_posterior,
    "discrepancy": lambda data: _fit_model_prior(data, learn_rho=False),
    "cokriging": lambda data: _fit_model_prior(data, learn_rho=True),
    "two-task": _fit_two_task,
    "guard": lambda data: _fit_model_prior(data, learn_rho=False, centred=True),
}


def fit_surrogate(name: str, data: SourceData) -> Surrogate:
    """Fit one surrogate by name (see :data:`SURROGATES`)."""
    if name not in _FITTERS:
        raise MixtuneError(f"unknown surrogate {name!r}; choose from {', '.join(SURROGATES)}")
    return _FITTERS[name](data)


def _prequential(name: str, data: SourceData, fits: dict | None = None) -> list[tuple[float, float, float]]:
    """``(y_i, mean, variance)`` of each query's ``log J`` predicted by ``name`` fitted to the
    model curve and the queries before it (the noise of the query included); without a model
    curve from the second query on. ``fits`` caches the fits on each prefix (key ``(name, n)``)."""
    fits = {} if fits is None else fits
    out = []
    for i in range(0 if data.mb_theta is not None else 1, data.n_queries):
        key = (name, i)
        if key not in fits:
            fits[key] = fit_surrogate(name, data.first(i))
        m, v = fits[key].predict_log(data.q_theta[i : i + 1])
        out.append((float(data.q_log[i]), float(m[0]), float(v[0] + data.q_var[i])))
    return out


def prequential_score(name: str, data: SourceData, fits: dict | None = None) -> float:
    """Sum over the queries of ``log p(y_i | model curve, queries before i)``.

    ``fits`` caches the fits on each prefix (key ``(name, n)``), so scoring after
    every new query costs one new fit per surrogate.
    """
    return float(sum(-0.5 * (math.log(2 * math.pi * s2) + (y - m) ** 2 / s2) for y, m, s2 in _prequential(name, data, fits)))


def calibration(name: str, data: SourceData, fits: dict | None = None) -> float:
    """How much wider the surrogate's error bars should be: the mean squared standardised error
    of its prequential predictions of the queries (1 if they were calibrated), at least 1.

    A GP fitted to a handful of queries learns a lengthscale that is often too long, and its
    posterior between the queries is then too sure: the predictions it made of each query
    before seeing it show by how much."""
    pred = _prequential(name, data, fits)
    if not pred:
        return 1.0
    return max(1.0, float(np.mean([(y - m) ** 2 / s2 for y, m, s2 in pred])))


def model_check(data: SourceData, extra=None) -> tuple[float, int, float]:
    """Do the queries contradict the model? ``(d2, n, p)``.

    ``d2 = r' S^-1 r`` with ``r`` the queries' ``log J`` minus the sampled
    models' mean ``log J`` at the queried thetas and ``S`` the models'
    covariance there plus the queries' variances (and ``extra``, an ``n x n``
    covariance the sampled models share: their common noise estimate's). If the
    plant were one of the sampled models, ``d2`` would be ``chi2(n)``; ``p`` is
    its upper tail.
    """
    n = data.n_queries
    if n == 0 or data.mb_samples is None:
        return 0.0, n, 1.0
    from scipy import stats

    d = data.box.shape[0]
    if d == 1:
        gx = data.mb_theta[:, 0]
        order = np.argsort(gx)
        curves = np.stack([np.interp(data.q_theta[:, 0], gx[order], row[order]) for row in data.mb_samples])
    else:
        pts, x = data.unit(data.mb_theta), data.unit(data.q_theta)
        idx = np.argmin(((x[:, None, :] - pts[None]) ** 2).sum(-1), axis=1)
        curves = data.mb_samples[:, idx]
    r = data.q_log - curves.mean(axis=0)
    S = np.atleast_2d(np.cov(curves, rowvar=False)) + np.diag(data.q_var)
    if extra is not None:
        S = S + np.asarray(extra, dtype=float)
    d2 = float(r @ np.linalg.solve(S, r))
    return d2, n, float(stats.chi2.sf(d2, n))


def select(data: SourceData, candidates=("data", "discrepancy", "cokriging"), fits: dict | None = None,
           prefer: str = "data", rule: str = "prequential", level: float = 0.05) -> tuple[Surrogate, dict]:
    """Pick a surrogate and fit it to all the data; returns it and the scores.

    ``rule='prequential'``: the candidate with the highest prequential score
    (ties go to the earlier one). ``rule='check'``: ``prefer`` (the surrogate
    that trusts the model) unless :func:`model_check` rejects the model at
    ``level``; then the best-scoring other candidate. The false alarm rate on a
    right model is then about ``level``, where the prequential comparison pays
    the discrepancy prior's spread on every query. Before any query ``prefer``
    is used.
    """
    if rule not in ("prequential", "check"):
        raise MixtuneError(f"rule={rule!r} must be 'prequential' or 'check'")
    fits = {} if fits is None else fits
    if data.mb_theta is None:
        candidates = ("data",)  # model-free: the only surrogate without a model curve
    elif data.mb_samples is None:
        candidates = tuple(c for c in candidates if c != "posterior") or ("data",)
    if data.n_queries == 0 or len(candidates) == 1:
        name = prefer if prefer in candidates else candidates[0]
        scores = {}
    elif rule == "check" and prefer in candidates:
        d2, n, p = model_check(data)
        scores = {"model_check_d2": d2, "model_check_p": p}
        name = prefer
        if p < level:
            others = [c for c in candidates if c != prefer]
            scores.update({c: prequential_score(c, data, fits) for c in others})
            name = max(others, key=lambda c: scores[c])
    else:
        scores = {c: prequential_score(c, data, fits) for c in candidates}
        name = max(candidates, key=lambda c: scores[c])
    key = (name, data.n_queries)
    if key not in fits:
        fits[key] = fit_surrogate(name, data)
    return fits[key], scores
