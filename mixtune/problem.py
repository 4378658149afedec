"""The tuning problem: everything a strategy needs to know besides the plant.

:class:`TuningProblem` holds the budget, the return, the policy and its box
``Theta``, the model-based grid, the model to identify (or a simulator the user
already has) and the identification input. Its defaults are the prototypical
example of Sec. 5.3.1.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .closed_loop import reference_signal
from .costs import ReturnSpec
from .errors import MixtuneError
from .excitation import Excitation
from .policies import Policy, ThesisIntegrator
from .sysid import ARX, PolynomialEstimator

__all__ = ["TuningProblem", "default_estimator", "MB_NOISE"]

#: How the model-based return treats output noise: ``'exact'`` adds the expected cost of output
#: noise (variance: the model's simulation residual) to every sampled model's return and needs a
#: linear loop; ``'none'`` is the thesis's noise-free return; ``'sample'`` runs each sampled model
#: once with its own noise (any loop, an actuator's too).
MB_NOISE = ("exact", "none", "sample")


def default_estimator() -> PolynomialEstimator:
    """The model identified unless told otherwise: ARX(10, 10), ``nk = 1``, TC kernels (Sec. 5.3.1)."""
    return ARX(na=10, nb=10, nk=1, kernel="tc")


@dataclass
class TuningProblem:
    """Everything a strategy needs besides the plant; defaults are the prototype (5.3.1).

    Parameters
    ----------
    n_total : int
        Plant samples in all (identification plus queries).
    spec : ReturnSpec
        Window ``T``, query length ``L``, discount, stage cost.
    policy : Policy
    bounds : (low, high) or d x 2
        The box ``Theta``.
    grid : ndarray
        Thetas of the model-based cost curve of the thesis's fixed splits.
    n_mc : int
        Sampled models (or simulator variants) per model-based point.
    estimator : PolynomialEstimator
        The model structure identified from the plant.
    mb_noise : {'exact', 'none', 'sample'}
        See :data:`MB_NOISE`.
    reference : float or array of ``L``
        The reference ``r_t``: a constant (a step from rest), or a profile of ``L`` samples.
    input_std : float
        Standard deviation of the white-noise identification input (when ``excitation`` is not given).
    excitation : Excitation, optional
        The identification input (:class:`mixtune.excitation.Excitation`: Gaussian, PRBS or
        multisine, inside bounds); default: white Gaussian noise of standard deviation ``input_std``.
    output_limits : (low, high), optional
        Bounds of the plant's output (deviations): a query is safe only if at most ``alpha`` of the
        sampled models' noise-free outputs leave them (:func:`mixtune.acquisition.check_points`).
    simulator : optional
        A simulator the user already has (:mod:`mixtune.simulators`) as the model-based source,
        instead of identifying a model: no identification experiment is run, and its ``n_mc``
        sampled variants give the model-based cost curve.
    actuator : callable, optional
        A static input nonlinearity the user knows, e.g. the actuator's limits
        (:class:`mixtune.plants.Saturation`): the model is identified from what the plant
        received, ``actuator(u)``, and its sampled models are simulated behind it.
    """

    n_total: int = 200
    spec: ReturnSpec = field(default_factory=ReturnSpec)
    policy: Policy = field(default_factory=ThesisIntegrator)
    bounds: tuple = (0.0, 0.5)
    grid: np.ndarray = field(default_factory=lambda: np.round(np.arange(0.0, 0.51, 0.1), 10))
    n_mc: int = 1000
    estimator: PolynomialEstimator = field(default_factory=default_estimator)
    mb_noise: str = "exact"
    reference: float | np.ndarray = 1.0
    input_std: float = 1.0
    simulator: object | None = None
    actuator: object | None = None
    excitation: Excitation | None = None
    output_limits: tuple | None = None

    def __post_init__(self):
        if self.n_total < 0 or int(self.n_total) != self.n_total:
            raise MixtuneError(f"n_total={self.n_total} must be a non-negative integer")
        if self.n_mc < 2:
            raise MixtuneError(f"n_mc={self.n_mc} must be >= 2 to give a sample variance")
        box = self.box
        if box.shape[0] != self.policy.n_params:
            raise MixtuneError(
                f"Theta has {box.shape[0]} dimension(s) but the policy {self.policy.name} has "
                f"{self.policy.n_params} parameter(s) ({', '.join(self.policy.param_names)})"
            )
        if self.mb_noise not in MB_NOISE:
            raise MixtuneError(f"mb_noise={self.mb_noise!r} must be 'exact', 'none' or 'sample'")
        if self.actuator is not None:
            if not callable(self.actuator):
                raise MixtuneError(f"actuator={self.actuator!r} must be callable, e.g. Saturation(-0.3, 0.3)")
            if self.mb_noise not in ("none", "sample"):
                raise MixtuneError("with an actuator the model-based return has no closed-form noise term: set "
                                   "mb_noise='none' (noise-free) or 'sample' (one noisy run per model)")
            if self.simulator is not None:
                raise MixtuneError("an actuator belongs in the simulator; do not set both")
        if self.excitation is not None and not isinstance(self.excitation, Excitation):
            raise MixtuneError(f"excitation={self.excitation!r} must be an Excitation, e.g. Excitation('prbs', 1.0)")
        if self.output_limits is not None:
            lo, hi = (float(x) for x in self.output_limits)
            if not lo < hi:
                raise MixtuneError(f"output_limits={self.output_limits!r} must be (low, high) with low < high")
            self.output_limits = (lo, hi)
            if self.simulator is not None:
                raise MixtuneError("output_limits are checked on identified models; a simulator's variants do not "
                                   "report their outputs: leave output_limits out")
        g = np.asarray(self.grid, dtype=float).reshape(-1, box.shape[0])
        if g.size == 0 or np.any(g < box[:, 0]) or np.any(g > box[:, 1]):
            raise MixtuneError(f"the model-based grid must be non-empty and inside Theta = {box.tolist()}")

    def _check(self) -> "TuningProblem":
        """Validate what ``__post_init__`` cannot see cheaply: the estimator's orders."""
        if self.simulator is not None:
            return self
        o = self.estimator._validated_orders()
        if o.nb == 0 and getattr(self.estimator, "n", 0) in (0, None):
            raise MixtuneError("the model has no input parameters (nb = 0); set nb (or n for FIR) >= 1")
        return self

    @property
    def box(self) -> np.ndarray:
        """``Theta`` as a ``d x 2`` array of ``(low, high)`` rows."""
        b = np.atleast_2d(np.asarray(self.bounds, dtype=float))
        if b.shape[-1] != 2 or np.any(b[:, 1] <= b[:, 0]) or not np.all(np.isfinite(b)):
            raise MixtuneError(f"Theta bounds {self.bounds!r} must be finite (low, high) pairs with low < high")
        return b

    @property
    def dim(self) -> int:
        """``d``, the number of policy parameters."""
        return self.box.shape[0]

    @property
    def max_queries(self) -> int:
        """The most queries of ``L`` samples the budget holds."""
        return self.n_total // self.spec.L

    @property
    def identification_input(self) -> Excitation:
        """The identification input: ``excitation``, else white noise of standard deviation ``input_std``."""
        return Excitation("gaussian", self.input_std) if self.excitation is None else self.excitation

    def reference_signal(self) -> np.ndarray:
        return reference_signal(self.reference, self.spec.L)

    def received(self, u, actuator=None) -> np.ndarray:
        """What the plant received of the input ``u``: ``actuator(u)`` (default: the declared one)."""
        actuator = self.actuator if actuator is None else actuator
        return u if actuator is None else np.asarray(actuator(u), dtype=float)
