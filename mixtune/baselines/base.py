"""What every tuner shares: one signature and one result type.

A tuner is ``tuner(oracle, problem, config=None, random_state=None) -> TuneResult``:
it spends the budget of ``oracle`` (a :class:`~mixtune.plants.BudgetedPlant`) on the
task of ``problem`` (policy, return, ``Theta``, reference) and returns ``theta*``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["TuneResult"]


@dataclass
class TuneResult:
    """``theta_star`` (``d``) and the tuner's own record of its steps (one tuple a query)."""

    theta_star: np.ndarray
    history: list = field(default_factory=list)
    extra: dict = field(default_factory=dict)
