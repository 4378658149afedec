"""The identification input: white Gaussian noise, a PRBS or a multisine, inside the rig's bounds.

:class:`Excitation` draws the input of one identification experiment from a random generator,
so that a seed gives the same asked input in any process. Amplitudes and bounds are deviations
from the operating point (the study converts the rig's raw units at its edge).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import MixtuneError

__all__ = ["Excitation", "EXCITATIONS"]

#: The identification inputs :class:`Excitation` draws.
EXCITATIONS = ("gaussian", "prbs", "multisine")


@dataclass(frozen=True)
class Excitation:
    """The identification input.

    Parameters
    ----------
    kind : {'gaussian', 'prbs', 'multisine'}
        ``'gaussian'``: white noise of standard deviation ``amplitude`` (the thesis's input).
        ``'prbs'``: a maximum-length binary sequence of levels ``+-amplitude``, from a random
        initial register (flat spectrum, the smallest peak for its power).
        ``'multisine'``: every harmonic of the record's length at once, with Schroeder's phases
        (a low crest factor) and a random time origin, scaled to the peak ``amplitude``.
    amplitude : float
        The standard deviation, the PRBS level or the multisine peak.
    low, high : float or None
        Bounds the input never leaves (it is clipped to them); ``None``: unbounded.

    Examples
    --------
    >>> u = Excitation("prbs", 2.0, low=-1.5).draw(63, np.random.default_rng(0))
    >>> sorted(set(u.tolist()))
    [-1.5, 2.0]
    """

    kind: str = "gaussian"
    amplitude: float = 1.0
    low: float | None = None
    high: float | None = None

    def __post_init__(self):
        if self.kind not in EXCITATIONS:
            raise MixtuneError(f"identification input {self.kind!r} is not known; use one of {', '.join(EXCITATIONS)}")
        if not (np.isfinite(self.amplitude) and self.amplitude > 0):
            raise MixtuneError(f"the identification amplitude {self.amplitude} must be a positive number")
        lo = -np.inf if self.low is None else self.low
        hi = np.inf if self.high is None else self.high
        if not lo < 0 < hi:
            raise MixtuneError(f"the identification bounds [{self.low}, {self.high}] must hold the operating point "
                               "strictly inside (low < u_offset < high)")

    def draw(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` samples of the input."""
        n = int(n)
        if self.kind == "gaussian":
            u = self.amplitude * rng.standard_normal(n)
        elif self.kind == "prbs":
            u = self.amplitude * self._prbs(n, rng)
        else:
            u = self.amplitude * self._multisine(n, rng)
        if self.low is not None or self.high is not None:
            u = np.clip(u, self.low, self.high)
        return u

    @staticmethod
    def _prbs(n: int, rng) -> np.ndarray:
        from scipy.signal import max_len_seq

        nbits = max(3, int(np.ceil(np.log2(n + 1))))
        state = rng.integers(0, 2, nbits)
        if not state.any():
            state[rng.integers(nbits)] = 1  # the all-zero register stays zero
        return 2.0 * max_len_seq(nbits, state=state, length=n)[0] - 1.0

    @staticmethod
    def _multisine(n: int, rng) -> np.ndarray:
        if n < 3:
            return np.ones(n)
        k = np.arange(1, (n - 1) // 2 + 1)
        phases = -np.pi * k * (k - 1) / k.size  # Schroeder
        t = (np.arange(n) + rng.integers(n))[:, None]
        x = np.cos(2 * np.pi * k * t / n + phases).sum(axis=1)
        return x / np.max(np.abs(x))
