"""Figures of the reproduced experiments (PNG)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["prototype_figures", "pyplot"]


def pyplot():
    """``matplotlib.pyplot`` on the non-interactive Agg backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def prototype_figures(results: dict, out) -> list[Path]:
    """Figs. 5.3 (true cost), 5.4 (reconstructions of one run), 5.5 (boxplot)."""
    plt = pyplot()
    paths = []
    # Fig 5.3
    th = np.array(results["true_cost_curve"]["theta"])
    c = np.array(results["true_cost_curve"]["cost"])
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.semilogy(th, c, color="k", lw=1.5, label="exact expected cost J(theta)")
    for lo, hi in results["stability_interval"]:
        ax.axvspan(max(lo, th[0]), min(hi, th[-1]), color="tab:green", alpha=0.15, label="asymptotically stable loop")
    ax.axvspan(*results["settings"]["bounds"], color="tab:blue", alpha=0.07, label="Theta (seed's search interval)")
    ax.plot(results["theta_opt"], results["j_opt"], "r*", ms=12, label=f"optimum theta={results['theta_opt']:.3f}, J={results['j_opt']:.3f}")
    ax.set(xlabel="theta", ylabel="J (log scale)", title="Prototype (5.37) with policy (5.38): true cost")
    ax.legend(fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    paths.append(out.figure(fig, "fig_5_3_true_cost.png", dpi=120))
    plt.close(fig)
    # Fig 5.4
    design = results["settings"]["design"]
    curves = results["example_run"].get(design, {})
    names = [n for n in ("model-based", "mixed-3", "model-free") if n in curves]
    if names:
        fig, axes = plt.subplots(1, len(names), figsize=(5 * len(names), 4), sharey=True)
        axes = np.atleast_1d(axes)
        for ax, name in zip(axes, names):
            cv = curves[name]
            g, m, s = np.array(cv["theta"]), np.array(cv["mean"]), np.array(cv["std"])
            tf = (lambda v: np.log10(np.maximum(v, 1e-300))) if cv["warp"] == "none" else (lambda v: np.asarray(v) / np.log(10))
            if cv["warp"] == "none":
                lo_b, hi_b = tf(np.maximum(m - 2 * s, 1e-3)), tf(m + 2 * s)
            else:
                lo_b, hi_b = tf(m - 2 * s), tf(m + 2 * s)
            ax.fill_between(g, lo_b, hi_b, color="tab:blue", alpha=0.2, label="GP +-2 sd")
            ax.plot(g, tf(m), color="tab:blue", label="GP posterior mean")
            mask = (th >= g[0]) & (th <= g[-1])
            ax.plot(th[mask], np.log10(c[mask]), "k--", lw=1, label="true cost")
            if cv["mb_theta"]:
                ax.errorbar(cv["mb_theta"], np.log10(cv["mb_mean"]), fmt="o", color="tab:orange", label="model-based points")
            if cv["mf_theta"]:
                ax.plot(cv["mf_theta"], np.log10(cv["mf_mean"]), "s", color="tab:red", label="model-free queries")
            ax.axvline(cv["theta_star"], color="tab:green", lw=1, label=f"theta* = {cv['theta_star']:.3f}")
            ax.set(title=name, xlabel="theta")
            ax.grid(alpha=0.3)
        axes[0].set_ylabel("log10 J")
        axes[0].legend(fontsize=7)
        fig.suptitle(f"Reconstructions of one run (design '{design}')")
        fig.tight_layout()
        paths.append(out.figure(fig, "fig_5_4_reconstructions.png", dpi=120))
        plt.close(fig)
    # Fig 5.5: true cost of theta* (top) and its regret J - J_opt (bottom), per design
    designs = results["designs"]
    j_opt = results["j_opt"]
    fig, axes = plt.subplots(2, len(designs), figsize=(5 * len(designs), 8), sharey="row", squeeze=False)
    for col, (dname, d) in enumerate(designs.items()):
        strat = d["strategies"]
        names = list(strat)
        ax = axes[0, col]
        ax.boxplot([strat[n]["true_cost"] for n in names], tick_labels=names, showfliers=True)
        ax.axhline(j_opt, color="r", lw=1, ls="--", label=f"J_opt = {j_opt:.3f}")
        ax.set_yscale("log")
        ax.set_title(f"design '{dname}'")
        ax.tick_params(axis="x", rotation=30)
        ax.grid(alpha=0.3, which="both")
        ax = axes[1, col]
        ax.boxplot([np.maximum(np.asarray(strat[n]["true_cost"]) - j_opt, 1e-5) for n in names], tick_labels=names)
        ax.set_yscale("log")
        ax.tick_params(axis="x", rotation=30)
        ax.grid(alpha=0.3, which="both")
    axes[0, 0].set_ylabel("true expected cost of theta*")
    axes[1, 0].set_ylabel("regret J(theta*) - J_opt (floor 1e-5)")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"{results['settings']['runs']} runs, N_tot={results['settings']['N_tot']}, grid of "
                 f"{len(results['settings']['grid'])} points, {results['settings']['model']}")
    fig.tight_layout()
    paths.append(out.figure(fig, "fig_5_5_boxplot.png", dpi=110))
    plt.close(fig)
    return paths
