"""The project's error types.

Bad input from a user raises :class:`MixtuneError` (a ``ValueError``), whose
message names the problem and the fix; anything else is a bug.
"""

from __future__ import annotations

__all__ = ["MixtuneError", "BudgetExceededError", "StoreError", "BudgetExhaustedError"]


class MixtuneError(ValueError):
    """Bad input: the message names the problem and how to fix it."""


class BudgetExceededError(MixtuneError):
    """A request would spend more plant samples than the budget has left."""


class BudgetExhaustedError(BudgetExceededError):
    """A study's budget cannot pay for the next experiment its strategy would propose."""


class StoreError(MixtuneError):
    """A study store that cannot be used: not a mixtune store, corrupt, too new, or busy."""
