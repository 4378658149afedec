"""Stage costs and the window-averaged return, Eqs. (5.2), (5.11), (5.33)-(5.35)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from .errors import MixtuneError

__all__ = ["quadratic_cost", "ReturnSpec"]


def quadratic_cost(y, u, r):
    """Stage cost ``c_t = (y_t - r_t)^2``, Eq. (5.11)."""
    return (y - r) ** 2


@dataclass(frozen=True)
class ReturnSpec:
    """How a query of ``L`` steps is turned into a return.

    The stage cost is ``cost(y, u, r) + u_weight u^2`` (``u``: the input as a deviation from the
    operating point); the default ``cost`` is ``(y - r)^2`` (5.11). Every window of ``T`` steps
    inside the ``L`` steps counts as one trajectory from another initial condition; the return is
    the mean over the ``L - T + 1`` windows of the discounted window sum, Eqs. (5.33)-(5.35).

    Examples
    --------
    >>> spec = ReturnSpec(T=2, L=3)
    >>> spec.weights().tolist()   # windows (c0 + c1) and (c1 + c2), averaged
    [0.5, 1.0, 0.5]
    """

    T: int = 10
    L: int = 50
    discount: float = 1.0
    cost: Callable = quadratic_cost
    #: weight of the input's square in the stage cost (0: the thesis's cost)
    u_weight: float = 0.0

    def __post_init__(self):
        if not (np.isfinite(self.u_weight) and self.u_weight >= 0):
            raise MixtuneError(f"u_weight={self.u_weight} must be a non-negative number (the input's weight)")
        if int(self.T) != self.T or self.T < 1:
            raise MixtuneError(f"T={self.T} must be a positive integer (the window length)")
        if int(self.L) != self.L or self.L < self.T:
            raise MixtuneError(f"L={self.L} must be an integer >= T={self.T}: a query must hold at least one window")
        if not 0 < self.discount <= 1:
            raise MixtuneError(f"discount={self.discount} must lie in (0, 1]")

    @property
    def n_windows(self) -> int:
        return self.L - self.T + 1

    def discount_weights(self) -> np.ndarray:
        return self.discount ** np.arange(self.T)

    def weights(self) -> np.ndarray:
        """``w`` with ``return = sum_t w_t c_t`` (the window average is linear in the costs)."""
        w = np.zeros(self.L)
        dw = self.discount_weights()
        for i in range(self.n_windows):
            w[i : i + self.T] += dw
        return w / self.n_windows

    @property
    def output_only(self) -> bool:
        """Whether the stage cost is the thesis's ``(y - r)^2``, which does not need the input."""
        return self.cost is quadratic_cost and self.u_weight == 0

    @property
    def quadratic(self) -> bool:
        """Whether the stage cost is ``(y - r)^2 + u_weight u^2`` (closed-form noise terms exist)."""
        return self.cost is quadratic_cost

    def stage_costs(self, y, u, r) -> np.ndarray:
        c = self.cost(y, u, r)
        if self.u_weight:
            with np.errstate(over="ignore", invalid="ignore"):
                c = c + self.u_weight * np.square(u)
        return c

    def window_sums(self, costs) -> np.ndarray:
        """Discounted sums of every window (last axis: ``L`` -> ``L - T + 1``)."""
        return sliding_window_view(costs, self.T, axis=-1) @ self.discount_weights()

    def returns(self, costs) -> np.ndarray:
        """Window-averaged return of cost trajectories (last axis of length ``L``)."""
        return costs @ self.weights()
