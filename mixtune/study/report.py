"""The figure of a study: the fusion GP's predicted cost with its points, the budget and theta*."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from ..experiments.figures import pyplot
from .._files import ctrl_c_deferred, write_atomic
from .study import Study
from ..errors import MixtuneError

__all__ = ["study_figure"]


def study_figure(study: Study, path) -> Path:
    """One panel per parameter: the predicted cost along that axis through ``theta*`` (others at ``theta*``)."""
    plt = pyplot()
    rec = study.best()
    budget = study.store.budget()
    if rec is None:
        raise MixtuneError("the study has no told experiment yet, so there is nothing to plot; tell one first")
    problem = study.strategy.problem
    box, names = problem.box, problem.policy.param_names
    d = box.shape[0]
    fig, axes = plt.subplots(1, d, figsize=(6.5 * d, 4.2), squeeze=False)
    for k, ax in enumerate(axes[0]):
        grid = np.linspace(box[k, 0], box[k, 1], 301)
        pts = np.tile(rec.theta_star, (grid.size, 1))
        pts[:, k] = grid
        m, v = rec.surrogate.predict(pts, warped=True)
        sd = np.sqrt(np.maximum(v, 0))
        back = np.exp if rec.surrogate.design.warp == "log" else (lambda z: z)
        ax.plot(grid, back(m), "k-", lw=1.5, label=f"{getattr(rec.surrogate, 'label', 'fusion GP')} (median)", zorder=4)
        ax.fill_between(grid, back(m - 1.96 * sd), back(m + 1.96 * sd), color="k", alpha=0.15, label="95 % band")
        mb = rec.evidence.mb
        if mb is not None:
            ax.errorbar(mb.theta[:, k], mb.mean, yerr=np.sqrt(mb.var), fmt="s", color="tab:blue", ms=5, capsize=3,
                        label=f"model-based ({rec.evidence.n_mb} samples, {mb.returns.shape[0]} models)")
        if rec.evidence.mf:
            th = np.array([e.theta[k] for e in rec.evidence.mf])
            jm = np.array([e.mean for e in rec.evidence.mf])
            sm = np.sqrt([e.var_mean for e in rec.evidence.mf])
            ax.errorbar(th, jm, yerr=sm, fmt="o", color="tab:red", ms=6, capsize=3, label=f"plant queries ({th.size})")
            for i, (a, b) in enumerate(zip(th, jm), start=1):
                ax.annotate(str(i), (a, b), textcoords="offset points", xytext=(4, 4), fontsize=8, color="tab:red")
        ax.axvline(rec.theta_star[k], color="tab:green", ls="--", lw=1.2,
                   label=f"theta* = {np.round(rec.theta_star, 4).tolist()}")
        positive = rec.surrogate.design.warp == "log"
        ax.set(xlabel=names[k], ylabel="return J", yscale="log" if positive else "linear")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    title = (f"{study.strategy.name}: {budget['used']} of {budget['n_tot']} samples used, "
             f"predicted J(theta*) = {rec.predicted_cost:.4g} [{rec.band[0]:.4g}, {rec.band[1]:.4g}]")
    if rec.model_checks is not None:
        title += "\n" + rec.model_checks.line()
    if rec.input_limits:
        title += "; " + limits_line(rec.input_limits)
    if rec.input_nonlinearity:
        title += "; " + nonlinearity_line(rec.input_nonlinearity)
    if rec.model_replaced:
        title += f"; the declared model missed its data by {rec.model_replaced['declared_misfit']:.2g} of the output's sd: " \
                 f"{rec.model_replaced['model']} in its place"
    if rec.noise_scale is not None:
        title += f"; the queries' outputs are quieter than the model's noise: its variance taken x {rec.noise_scale:.2g}"

    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    buf = io.BytesIO()
    with ctrl_c_deferred():
        fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    path = Path(path)
    write_atomic(path, buf.getvalue())
    return path


def nonlinearity_line(found: dict) -> str:
    """What the figure says of an input nonlinearity other than limits the strategy found."""
    if found.get("kind") == "dead-zone":
        return f"the input found behind a dead zone of width {found['width']:.3g}"
    if found.get("kind") == "cubic":
        return f"the input found behind a cubic u + {found['a']:.3g} u^3"
    return f"the input found behind {found}"


def limits_line(limits) -> str:
    """What the figure says of actuator limits the strategy found (``None``: an open side)."""
    low, high = ("open" if x is None else f"{x:.3g}" for x in limits)
    return f"actuator limits found: [{low}, {high}]"
