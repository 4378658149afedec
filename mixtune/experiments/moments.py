"""Reproduction of Sec. 5.2.1: propagated moments of the return vs Monte Carlo (Figs. 5.1, 5.2)."""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
from scipy import stats

from ..moments import (
    FIRPosterior,
    chi2_from_moments,
    distances,
    monte_carlo_returns,
    propagate_first_order,
    propagate_second_order,
)
from ..plants import make_plant
from ..policies import Proportional
from ..sysid import FIR
from .figures import pyplot
from .._files import claimed
from ..errors import MixtuneError

__all__ = ["MomentsConfig", "run_moments"]


@dataclass
class MomentsConfig:
    seed: int = 0
    n_mc: int = 10000
    n_samples: int = 500
    noise_variance: float = 0.1
    n_taps: int = 50
    T: int = 10
    thetas: tuple = (-1.0, -0.5, 0.0, 1.0)


def _dist_or_none(mean, var, kind, T):
    if var <= 0 or (kind == "chi2" and mean <= 0):
        return None
    return stats.norm(mean, np.sqrt(var)) if kind == "gauss" else chi2_from_moments(mean, var, T)


def run_moments(config: MomentsConfig, out_dir=None) -> dict:
    """Identify the FIR posterior, propagate, run Monte Carlo, write results.json and the figures."""
    if config.n_mc < 10:
        raise MixtuneError(f"--mc {config.n_mc} is too small for a distribution comparison (n_mc); use at least 10")
    with claimed(out_dir, "out/moments") as out:
        return _run_moments(config, out)


def _run_moments(config, out):
    ss_id, ss_plant, ss_mc = np.random.SeedSequence(config.seed).spawn(3)
    plant = make_plant("prototype", noise_variance=config.noise_variance, random_state=np.random.default_rng(ss_plant))
    u = np.random.default_rng(ss_id).standard_normal(config.n_samples)
    est = FIR(n=config.n_taps, nk=1, kernel="tc").fit(u, plant.identify(u))
    post = FIRPosterior.from_estimator(est, noise_variance=config.noise_variance)
    policy = Proportional()
    res = {"mc": {"mean": [], "var": []}, "gaussian": {"mean": [], "var": [], "ks": [], "w1": []},
           "chi2": {"ks": [], "w1": []}, "second_order": {"mean": [], "var": [], "ks": [], "w1": []},
           "second_order_chi2": {"ks": [], "w1": []}}
    samples = {}
    rng_mc = np.random.default_rng(ss_mc)
    for th in config.thetas:
        mc = monte_carlo_returns(post, policy, th, config.T, 1.0, config.n_mc, rng_mc)
        samples[th] = mc
        first = propagate_first_order(post, policy, th, config.T)
        second = propagate_second_order(post, policy, th, config.T)
        res["mc"]["mean"].append(float(mc.mean()))
        res["mc"]["var"].append(float(mc.var(ddof=1)))
        for key, mom in (("gaussian", first), ("second_order", second)):
            res[key]["mean"].append(mom.j_mean)
            res[key]["var"].append(mom.j_var)
        for key, mom, kind in (("gaussian", first, "gauss"), ("chi2", first, "chi2"),
                               ("second_order", second, "gauss"), ("second_order_chi2", second, "chi2")):
            dist = _dist_or_none(mom.j_mean, mom.j_var, kind, config.T)
            ks, w1 = distances(mc, dist) if dist is not None else (float("nan"), float("nan"))
            res[key]["ks"].append(ks)
            res[key]["w1"].append(w1)
    results = {
        "experiment": "moments",
        "settings": {"N": config.n_samples, "sigma2": config.noise_variance, "T": config.T, "n_mc": config.n_mc,
                     "seed": config.seed, "fir_taps": config.n_taps, "kernel": "tc",
                     "hyperparameters": est.hyperparameters_, "policy": "u_t = theta (r_t - y_t)", "reference": "step"},
        "theta": [float(t) for t in config.thetas],
        **res,
    }
    out.write("results.json", json.dumps(results, indent=1))
    _figures(results, samples, config, out)
    return results | {"out_dir": str(out.path)}


def _figures(results, samples, config, out):
    plt = pyplot()

    for fname, kinds in (("fig_5_1_gaussian.png", ("best", "gaussian", "second_order")), ("fig_5_2_chi2.png", ("chi2", "second_order_chi2"))):
        ncol = 2 if len(config.thetas) > 2 else len(config.thetas)
        nrow = int(np.ceil(len(config.thetas) / ncol))
        fig, axes = plt.subplots(nrow, ncol, figsize=(6 * ncol, 4 * nrow), squeeze=False)
        for i, (ax, th) in enumerate(zip(axes.ravel(), config.thetas)):
            mc = samples[th]
            lo, hi = np.percentile(mc, [0.1, 99.9])
            x = np.linspace(lo - 0.1 * (hi - lo), hi + 0.1 * (hi - lo), 400)
            ax.hist(mc, bins=80, range=(x[0], x[-1]), density=True, color="tab:blue", alpha=0.5, label="Monte Carlo")
            for kind in kinds:
                if kind == "best":
                    mu, sd = stats.norm.fit(mc)
                    ax.plot(x, stats.norm(mu, sd).pdf(x), "r", label="best-fit Gaussian")
                    continue
                src = "gaussian" if kind in ("gaussian", "chi2") else "second_order"
                mean, var = results[src]["mean"][i], results[src]["var"][i]
                dist = _dist_or_none(mean, var, "chi2" if "chi2" in kind else "gauss", config.T)
                if dist is None:
                    continue
                style = "g" if kind in ("gaussian", "chi2") else "m--"
                label = {"gaussian": "propagated Gaussian (1st order)", "second_order": "2nd-order Gaussian",
                         "chi2": "chi-square (1st-order moments)", "second_order_chi2": "chi-square (2nd-order moments)"}[kind]
                ax.plot(x, dist.pdf(x), style, label=f"{label}, KS={results[kind]['ks'][i]:.2f}")
            ax.set(title=f"theta = {th:g}", xlabel="J")
            ax.legend(fontsize=7)
        fig.suptitle("Distribution of the return J over the FIR posterior and the noise (T=10, P control)")
        fig.tight_layout()
        out.figure(fig, fname, dpi=110)
        plt.close(fig)
