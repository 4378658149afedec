"""Cost estimates: the model-based Monte Carlo distribution (5.34)-(5.35) and the
model-free estimate of one query (5.36)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .closed_loop import closed_loop_stable, expected_stage_costs, simulate
from .costs import ReturnSpec
from .policies import Policy
from .sysid import ModelSamples
from .sysid._polynomial import stable_coefficient_major
from ._validation import check_random_state
from .errors import MixtuneError

__all__ = ["ModelBasedCost", "ModelFreeEstimate", "model_based_cost", "model_free_estimate"]


@dataclass
class ModelBasedCost:
    """Monte Carlo distribution of the return over sampled models, per theta.

    Attributes
    ----------
    theta : ndarray, ``K x d``
    mean, var : ndarray, ``K``
        Sample mean and sample variance of the returns, Eq. (5.34).
    returns : ndarray, ``M x K``
        Window-averaged return of each sampled model, Eq. (5.35).
    unstable_fraction : ndarray, ``K``
        Fraction of sampled models whose closed loop is unstable at each theta
        (NaN for policies without a transfer function).
    open_loop_unstable_fraction : float
    noise : str
        ``'none'`` (the thesis's noise-free return) or ``'exact'`` (expected noise contribution added).
    outside_fraction : ndarray, ``K``, or None
        With output limits, the fraction of sampled models whose output leaves them at some step
        of the query (the noise-free output; with ``noise='sample'`` the model's noisy run).
    """

    theta: np.ndarray
    mean: np.ndarray
    var: np.ndarray
    returns: np.ndarray
    unstable_fraction: np.ndarray
    open_loop_unstable_fraction: float
    noise: str = "none"
    outside_fraction: np.ndarray | None = None

    def arrays(self) -> dict[str, np.ndarray]:
        """The fields as arrays, for :func:`numpy.savez` (:meth:`from_arrays` reads them back exactly)."""
        out = {"theta": self.theta, "mean": self.mean, "var": self.var, "returns": self.returns,
               "unstable_fraction": self.unstable_fraction,
               "open_loop_unstable_fraction": np.asarray(self.open_loop_unstable_fraction, dtype=float),
               "noise": np.asarray(str(self.noise))}
        if self.outside_fraction is not None:
            out["outside_fraction"] = self.outside_fraction
        return {k: np.asarray(v) for k, v in out.items()}

    @classmethod
    def from_arrays(cls, arrays) -> "ModelBasedCost":
        """The cost :meth:`arrays` gave; :class:`~mixtune.errors.MixtuneError` if they do not fit together."""
        try:
            theta = np.asarray(arrays["theta"], dtype=float)
            returns = np.asarray(arrays["returns"], dtype=float)
            k = theta.shape[0]
            vectors = {n: np.asarray(arrays[n], dtype=float) for n in ("mean", "var", "unstable_fraction")}
            outside = arrays.get("outside_fraction")
            if theta.ndim != 2 or returns.ndim != 2 or returns.shape[1] != k or \
                    any(v.shape != (k,) for v in vectors.values()) or (outside is not None and np.shape(outside) != (k,)):
                raise ValueError("shapes")
            return cls(theta=theta, returns=returns, **vectors,
                       open_loop_unstable_fraction=float(arrays["open_loop_unstable_fraction"]),
                       noise=str(arrays["noise"]), outside_fraction=None if outside is None else np.asarray(outside, dtype=float))
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise MixtuneError(f"the kept model-based cost is not readable ({exc})") from None

    @classmethod
    def from_returns(cls, theta, returns, unstable_fraction, open_loop_unstable_fraction: float,
                     noise: str, outside_fraction=None) -> "ModelBasedCost":
        """Mean and sample variance (5.34) of an ``M x K`` array of returns. Overflow of strongly
        unstable sampled loops is kept, at the largest finite value divided by 1e6."""
        big = np.finfo(float).max / 1e6
        returns = np.where(np.isfinite(returns), np.minimum(returns, big), big)
        with np.errstate(over="ignore", invalid="ignore"):
            mean = returns.mean(axis=0)
            var = returns.var(axis=0, ddof=1) if returns.shape[0] > 1 else np.zeros(returns.shape[1])
        return cls(theta=theta, mean=mean, var=var, returns=returns, unstable_fraction=unstable_fraction,
                   open_loop_unstable_fraction=open_loop_unstable_fraction, noise=noise,
                   outside_fraction=outside_fraction)


def model_based_cost(
    samples: ModelSamples,
    policy: Policy,
    theta,
    spec: ReturnSpec,
    reference=1.0,
    noise: str = "none",
    noise_variance: float | None = None,
    actuator=None,
    random_state=None,
    output_limits=None,
) -> ModelBasedCost:
    """Closed-loop return of every sampled model under every theta, Eqs. (5.34)-(5.35).

    All ``M`` models and ``K`` thetas are simulated together (one loop over the
    ``L`` time steps). With ``noise='exact'`` the expected contribution of white
    output noise of variance ``noise_variance`` (default: the samples' noise
    variance) is added in closed form; the policy must then be linear and the
    cost quadratic. With ``noise='sample'`` each model runs once with its own draw of that
    noise in the loop (``random_state``; the same draw at every theta, so thetas are
    compared with common random numbers): any policy, cost or actuator, and the spread of
    the returns holds the run-to-run scatter a query sees. ``actuator`` (e.g.
    :class:`mixtune.plants.Saturation`): a static input nonlinearity every sampled model
    receives its input through (``noise='none'`` or ``'sample'``). ``output_limits``
    ``(low, high)``: also count, per theta, the sampled models whose output leaves them
    (:attr:`ModelBasedCost.outside_fraction`).
    """
    theta = policy.check_theta(theta)
    num, den = samples.input_polynomials()
    if noise not in ("none", "exact", "sample"):
        raise MixtuneError(f"noise={noise!r} is not valid; use 'none', 'exact' or 'sample'")
    if actuator is not None and noise == "exact":
        raise MixtuneError("the exact noise term needs a linear loop; with an actuator use noise='none'")
    if noise == "exact" and not spec.quadratic:
        raise MixtuneError("noise='exact' needs the quadratic cost; use noise='none' with a custom cost")
    nv = samples.noise_variance if noise_variance is None else float(noise_variance)
    if noise == "sample" and not (np.isfinite(nv) and nv >= 0):
        raise MixtuneError(f"noise_variance={nv} must be a non-negative number")
    # one noise sequence per model, drawn before the blocks: the draw does not depend on them
    draw = np.sqrt(nv) * check_random_state(random_state).standard_normal((num.shape[0], 1, spec.L)) \
        if noise == "sample" else None
    # blocks of models whose trajectories hold at most _BLOCK_ELEMENTS numbers each
    block = max(1, _BLOCK_ELEMENTS // max(theta.shape[0] * spec.L, 1))
    returns, stable, outside = [], [], []
    for lo in range(0, num.shape[0], block):
        r, s, o = _returns_block(num[lo : lo + block], den[lo : lo + block], policy, theta, spec, reference, noise,
                                 nv, actuator, None if draw is None else draw[lo : lo + block], output_limits)
        returns.append(r)
        stable.append(s)
        outside.append(o)
    unstable = 1.0 - np.concatenate(stable).mean(axis=0) if policy.linear else np.full(theta.shape[0], np.nan)
    out = None if output_limits is None else np.concatenate(outside).mean(axis=0)
    return ModelBasedCost.from_returns(theta, np.concatenate(returns), unstable, samples.unstable_fraction, noise,
                                       outside_fraction=out)


def _outside(y, output_limits) -> np.ndarray:
    """Whether each trajectory (last axis: time) leaves ``(low, high)`` at some step (NaN counts)."""
    lo, hi = output_limits
    with np.errstate(invalid="ignore"):
        inside = (y >= lo) & (y <= hi)
    return ~inside.all(axis=-1)


#: Largest trajectory array (models x thetas x L numbers, 16 MB) the cost engine builds at once (larger
#: blocks fall out of the cache: measured linear in the models only from about this size down).
_BLOCK_ELEMENTS = 2**21


def _returns_block(num, den, policy, theta, spec, reference, noise, nv, actuator=None, draw=None,
                   output_limits=None):
    """Returns (``models x K``), closed-loop stability (the linear loop's, without the actuator)
    and, with ``output_limits``, whether each output leaves them, of one block of models;
    ``draw``: the block's noise for ``noise='sample'``."""
    stable = outside = None
    if noise in ("none", "sample"):
        quadratic = spec.output_only  # it ignores u: the loop may skip it
        traj = simulate(num, den, policy, theta, spec.L, reference, noise=draw,
                        inputs=not quadratic or draw is not None, actuator=actuator)
        if output_limits is not None:  # before the fast path squares the output in place
            outside = _outside(traj.y, output_limits)
        with np.errstate(over="ignore", invalid="ignore"):
            if quadratic:  # sum_t w_t (y_t - r_t)^2 in one pass over the time-major signal
                e = np.moveaxis(traj.y, -1, 0)  # this block's own buffer: squared in place
                e -= traj.r.reshape((-1,) + (1,) * (traj.y.ndim - 1))
                e *= e
                returns = np.tensordot(spec.weights(), e, axes=(0, 0))
            else:
                returns = spec.returns(spec.stage_costs(traj.y, traj.u, traj.r))
        if traj.characteristic is not None:  # the loop's polynomial, already built
            stable = stable_coefficient_major(traj.characteristic)
    else:
        costs = expected_stage_costs(num, den, policy, theta, spec.L, nv, reference, spec.u_weight)
        with np.errstate(over="ignore", invalid="ignore"):
            returns = spec.returns(costs)
        if output_limits is not None:
            outside = _outside(simulate(num, den, policy, theta, spec.L, reference, inputs=False).y, output_limits)
    if stable is None and policy.linear:
        stable = closed_loop_stable(num, den, policy, theta)
    return returns, stable, outside


@dataclass
class ModelFreeEstimate:
    """Estimate of the return from one query of the real plant, Eq. (5.36).

    Attributes
    ----------
    theta : ndarray, ``d``
    mean : float
        Mean of the ``L - T + 1`` window sums.
    var_thesis : float
        The thesis's reliability: sample variance of the (overlapping) window sums.
    var_mean : float
        Variance of the mean corrected for the overlap: a Bartlett (Newey-West)
        long-run variance of the window sums with bandwidth ``T``, divided by the
        number of windows.
    window_sums : ndarray
    """

    theta: np.ndarray
    mean: float
    var_thesis: float
    var_mean: float
    window_sums: np.ndarray


def model_free_estimate(costs, spec: ReturnSpec, theta=None) -> ModelFreeEstimate:
    """Model-free estimate of the return from the stage costs of one query."""
    costs = np.asarray(costs, dtype=float)
    if costs.shape != (spec.L,):
        raise MixtuneError(f"expected {spec.L} stage costs (one query of L steps), got shape {costs.shape}")
    s = spec.window_sums(costs)
    n = s.size
    mean = float(s.mean())
    var_thesis = float(np.sum((s - mean) ** 2) / (n - 1)) if n > 1 else 0.0
    d = s - mean
    lrv = float(d @ d / n)
    for k in range(1, min(spec.T, n - 1) + 1):
        lrv += 2.0 * (1.0 - k / (spec.T + 1)) * float(d[k:] @ d[:-k] / n)
    var_mean = max(lrv, float(d @ d / n)) / n
    th = None if theta is None else np.atleast_1d(np.asarray(theta, dtype=float))
    return ModelFreeEstimate(theta=th, mean=mean, var_thesis=var_thesis, var_mean=var_mean, window_sums=s)
