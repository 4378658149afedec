"""Fitting and optimising helpers shared by the GP models: a reproducible marginal-likelihood
fit, and local optima of a BoTorch acquisition from given starts."""

from __future__ import annotations

import copy
import hashlib
import warnings
from contextlib import contextmanager
from contextvars import ContextVar

import numpy as np

__all__ = ["fit_seeded", "kept_fits", "local_optima"]

#: where :func:`fit_seeded` keeps and looks up its results, when a caller set one (:func:`kept_fits`)
_KEPT: ContextVar[dict | None] = ContextVar("mixtune_kept_fits", default=None)


@contextmanager
def kept_fits(kept: dict):
    """Within the block, :func:`fit_seeded` keeps each fit's hyperparameters in ``kept`` (JSON-ready),
    keyed by everything the fit depends on, and takes them from there instead of fitting again:
    a process that is given the dict of another gets the same models without their optimisation."""
    token = _KEPT.set(kept)
    try:
        yield kept
    finally:
        _KEPT.reset(token)


def _fit_key(model) -> str:
    """A digest of what a marginal-likelihood fit of ``model`` depends on: its module tree, every
    parameter and buffer, and each module's plain tensors, arrays and numbers (the training data,
    fixed noise, a prior mean's curve)."""
    import torch

    h = hashlib.sha256(repr(model).encode())

    def add(name, v):
        if isinstance(v, torch.Tensor):
            v = v.detach().cpu().numpy()
        if isinstance(v, np.ndarray):
            h.update(f"{name}:{v.dtype}:{v.shape}".encode())
            h.update(np.ascontiguousarray(v).tobytes())
        elif isinstance(v, (bool, int, float, str)) or v is None:
            h.update(f"{name}={v!r}".encode())
        elif isinstance(v, (tuple, list)):
            for i, x in enumerate(v):
                add(f"{name}[{i}]", x)

    add("train_targets", getattr(model, "train_targets", None))
    for k, v in model.state_dict().items():
        add(k, v)
    for prefix, mod in model.named_modules():
        for k, v in sorted(vars(mod).items()):
            if k != "training" and not k.startswith("_"):
                add(f"{prefix}.{k}", v)
    return h.hexdigest()


def _parameters(model) -> dict:
    return {k: p.detach().cpu().reshape(-1).tolist() for k, p in model.named_parameters()}


def _load_parameters(model, values: dict) -> bool:
    import torch

    params = dict(model.named_parameters())
    if set(params) != set(values) or any(len(values[k]) != p.numel() for k, p in params.items()):
        return False
    with torch.no_grad():
        for k, p in params.items():
            p.copy_(torch.tensor(values[k], dtype=p.dtype).reshape(p.shape))
    return True


def fit_seeded(model) -> str | None:
    """Fit a GPyTorch/BoTorch model's hyperparameters by (MAP) marginal likelihood, reproducibly.

    BoTorch retries a failed fit from random draws of the priors: they are seeded,
    without touching the caller's global torch generator. Returns ``None``, or a
    warning when the optimiser failed and the prior-based hyperparameters are kept.
    The model is left in eval mode. Inside :func:`kept_fits` a fit of the same model on
    the same data is taken from the kept results (the same numbers, to the last bit).
    """
    kept = _KEPT.get()
    key = None if kept is None else _fit_key(model)
    if key is not None and key in kept:
        entry = kept[key]
        if isinstance(entry, dict) and _load_parameters(model, entry.get("parameters", {})):
            model.eval()
            return entry.get("warning")
    msg = _fit(model)
    if key is not None:
        kept[key] = {"parameters": _parameters(model), "warning": msg}
    return msg


def _fit(model) -> str | None:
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
