"""Fitting and optimising helpers shared by the GP models: a reproducible marginal-likelihood
fit, and local optima of a BoTorch acquisition from given starts."""

from __future__ import annotations

import copy

import warnings

import numpy as np

__all__ = ["fit_seeded", "local_optima"]


def fit_seeded(model) -> str | None:
    """Fit a GPyTorch/BoTorch model's hyperparameters by (MAP) marginal likelihood, reproducibly.

    BoTorch retries a failed fit from random draws of the priors: they are seeded,
    without touching the caller's global torch generator. Returns ``None``, or a
    warning when the optimiser failed and the prior-based hyperparameters are kept.
    The model is left in eval mode.
    """
    import torch
    from botorch.exceptions.warnings import InputDataWarning
    from botorch.fit import fit_gpytorch_mll
    from gpytorch.mlls import ExactMarginalLogLikelihood

    mll = ExactMarginalLogLikelihood(model.likelihood, model)
    initial = copy.deepcopy(model.state_dict())
    try:
        with warnings.catch_warnings(), torch.random.fork_rng():
            warnings.simplefilter("ignore", InputDataWarning)
            torch.manual_seed(0)
            fit_gpytorch_mll(mll)
        msg = None if _predicts(model) else "hyperparameter fit gave a model that cannot predict; prior hyperparameters kept"
    except Exception as exc:  # noqa: BLE001 - a failed fit keeps the prior's hyperparameters
        msg = f"hyperparameter fit failed ({type(exc).__name__}); prior hyperparameters kept"
    if msg is not None:
        model.load_state_dict(initial)
    model.eval()
    return msg


def _predicts(model) -> bool:
    """Whether a fitted model's posterior at its training inputs is finite: hyperparameters that
    make its covariance singular in floating point (an outputscale that ran away from few points)
    would fail every later prediction."""
    import torch
    from linear_operator.utils.errors import NotPSDError

    model.eval()
    x = model.train_inputs[0]
    if x.shape[-2] == 0:
        return True
    task = getattr(model, "_task_feature", None)
    if task is not None:  # a multi-task GP is asked at its inputs without the task column
        x = torch.cat([x[..., :task], x[..., task + 1:]], dim=-1) if task >= 0 else \
            torch.cat([x[..., :x.shape[-1] + task], x[..., x.shape[-1] + task + 1:]], dim=-1)
    try:
        with torch.no_grad():
            post = model.posterior(x)
            ok = bool(torch.isfinite(post.mean).all() and torch.isfinite(post.variance).all())
    except (NotPSDError, RuntimeError, ValueError):
        ok = False
    model.train()
    return ok


def local_optima(acqf, x0) -> tuple[np.ndarray, np.ndarray]:
    """Local maxima of a BoTorch acquisition on the unit box by ``optimize_acqf`` (L-BFGS-B),
    one from each start of ``x0`` (``n x d``, unit box): ``(n x d optima, n values)``.
    The optimiser's chatter on flat regions is silenced; callers check what they get."""
    import torch
    from botorch.optim import optimize_acqf

    x0 = torch.as_tensor(np.asarray(x0, dtype=float), dtype=torch.float64).unsqueeze(1)
    d = x0.shape[-1]
    unit = torch.stack([torch.zeros(d), torch.ones(d)]).to(torch.float64)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        x, vals = optimize_acqf(acqf, bounds=unit, q=1, num_restarts=x0.shape[0], batch_initial_conditions=x0,
                                return_best_only=False)
    return x.detach().numpy().reshape(x0.shape[0], d), vals.detach().numpy().reshape(-1)
