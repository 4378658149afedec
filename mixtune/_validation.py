"""Input validation shared by every entry point.

Each check raises :class:`ValueError` (or :class:`TypeError`) with a message that
names the bad value and says how to fix it.
"""

from __future__ import annotations

import numbers

import numpy as np

from .errors import MixtuneError

__all__ = [
    "check_random_state",
    "check_signal",
    "check_io",
    "check_order",
    "check_positive",
    "NotFittedError",
    "check_is_fitted",
]


class NotFittedError(ValueError, AttributeError):
    """Raised when an estimator is used before ``fit``."""


def check_random_state(random_state):
    """Turn ``random_state`` (None, int or Generator) into a ``numpy.random.Generator``.

    Examples
    --------
    >>> g = check_random_state(0)
    >>> float(g.standard_normal()) == float(check_random_state(0).standard_normal())
    True
    """
    if random_state is None or isinstance(random_state, (numbers.Integral, np.integer)):
        return np.random.default_rng(random_state)
    if isinstance(random_state, np.random.Generator):
        return random_state
    if isinstance(random_state, np.random.SeedSequence):
        return np.random.default_rng(random_state)
    raise TypeError(
        f"random_state={random_state!r} is not valid; pass None, an int seed or a "
        "numpy.random.Generator"
    )


def check_signal(x, name: str, *, min_length: int = 1) -> np.ndarray:
    """Return ``x`` as a finite 1-D float array of at least ``min_length`` samples."""
    arr = np.asarray(x, dtype=float)
    if arr.ndim == 2 and 1 in arr.shape:
        arr = arr.ravel()
    if arr.ndim != 1:
        raise MixtuneError(
            f"`{name}` must be a 1-D signal, got an array of shape {arr.shape}; "
            "pass one channel as a 1-D sequence"
        )
    if arr.size == 0:
        raise MixtuneError(f"`{name}` is empty; pass at least {min_length} samples")
    if arr.size < min_length:
        raise MixtuneError(
            f"`{name}` has {arr.size} samples but at least {min_length} are needed; "
            "collect more data or lower the model orders"
        )
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = np.flatnonzero(bad)
        raise MixtuneError(
            f"`{name}` contains {idx.size} NaN/inf value(s) (first at index {idx[0]}); "
            "remove or interpolate them before identification"
        )
    return arr


def check_io(u, y, *, min_length: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Validate an input/output record: finite, 1-D, equal lengths."""
    u = check_signal(u, "u")
    y = check_signal(y, "y")
    if u.size != y.size:
        raise MixtuneError(
            f"`u` has {u.size} samples but `y` has {y.size}; pass signals of equal length"
        )
    if u.size < min_length:
        raise MixtuneError(
            f"the data have {u.size} samples but this model needs at least {min_length}; "
            "collect more data or lower the model orders"
        )
    return u, y


def check_order(value, name: str, *, minimum: int = 0) -> int:
    """Validate a model order (a non-negative integer)."""
    if isinstance(value, bool) or not isinstance(value, (numbers.Integral, np.integer)):
        raise TypeError(f"`{name}`={value!r} must be an integer")
    if value < minimum:
        raise MixtuneError(f"`{name}`={value} must be >= {minimum}")
    return int(value)


def check_positive(value, name: str) -> float:
    """Validate a strictly positive finite scalar (a hyperparameter, a variance)."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise TypeError(f"`{name}`={value!r} must be a positive number") from None
    if not np.isfinite(v) or v <= 0:
        raise MixtuneError(f"`{name}`={value!r} must be a positive finite number")
    return v


def check_is_fitted(estimator, attribute: str = "parameters_") -> None:
    """Raise :class:`NotFittedError` if ``estimator`` has not been fitted."""
    if not hasattr(estimator, attribute):
        raise NotFittedError(
            f"this {type(estimator).__name__} is not fitted yet; call `fit(u, y)` first"
        )
