"""Impulse-response fit of kernel-based FIR (TC, DC, DI) vs plain least squares.

Random stable 30th-order systems, white-noise input, N = 500, SNR = 10,
FIR of n = 100 taps; fit = 100 * (1 - |g - g_hat| / |g - mean(g)|) over 100 taps.

    python benchmarks/sysid_accuracy.py [--systems 30] [--seed 0]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from rich.console import Console
from rich.table import Table
from scipy import stats
from scipy.signal import lfilter
from threadpoolctl import threadpool_limits

from mixtune.sysid import FIR


def random_system(order: int, rng: np.random.Generator, r_min: float = 0.3, r_max: float = 0.95, slow: float | None = None):
    """A random stable SISO system of the given order (pole moduli in [r_min, r_max]), strictly proper.

    ``slow``: the modulus of one extra pole pair close to the unit circle (e.g. 0.98).
    """
    n_pairs = order // 2
    rad = rng.uniform(r_min, r_max, n_pairs)
    if slow is not None:
        rad[0] = slow
    ang = rng.uniform(0, np.pi, n_pairs)
    poles = np.r_[rad * np.exp(1j * ang), rad * np.exp(-1j * ang)]
    if order % 2:
        poles = np.r_[poles, rng.uniform(-0.95, 0.95)]
    den = np.real(np.poly(poles))
    num = np.r_[0.0, rng.standard_normal(order)]
    return num, den


def fit_percent(g, gh):
    return 100.0 * (1.0 - np.linalg.norm(g - gh) / np.linalg.norm(g - g.mean()))


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--systems", type=int, default=30)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--n-samples", type=int, default=500)
    p.add_argument("--taps", type=int, default=100)
    p.add_argument("--snr", type=float, default=10.0)
    p.add_argument("--r-min", type=float, default=0.3, help="smallest pole modulus (0 = poles spread over the disk)")
    p.add_argument("--slow-pole", type=float, default=None, help="modulus of one pole pair near the unit circle (e.g. 0.98)")
    p.add_argument("--grid", type=int, default=50, help="points per axis of the TC likelihood grid check (0 = skip)")
    args = p.parse_args()
    rng = np.random.default_rng(args.seed)
    methods = {"TC": "tc", "DC": "dc", "DI": "di", "LS": None}
    fits = {k: [] for k in methods}
    times = {k: 0.0 for k in methods}
    gaps, on_bound = [], 0
    imp = np.eye(1, args.taps)[0]
    with threadpool_limits(1):
        for _ in range(args.systems):
            num, den = random_system(30, rng, r_min=args.r_min, slow=args.slow_pole)
            g = lfilter(num, den, imp)
            u = rng.standard_normal(args.n_samples)
            y0 = lfilter(num, den, u)
            y = y0 + np.sqrt(np.var(y0) / args.snr) * rng.standard_normal(u.size)
            for name, kern in methods.items():
                t0 = time.perf_counter()
                m = FIR(n=args.taps, kernel=kern).fit(u, y)
                times[name] += time.perf_counter() - t0
                fits[name].append(fit_percent(g, m.impulse_response(args.taps)))
                if name == "TC" and args.grid:
                    gaps.append(grid_gap(m, u, y, args.taps, args.grid))
                    on_bound += not 2e-6 < m.hyperparameters_["beta"] < 1 - 1e-6  # beta pinned at a bound
    table = Table(title=f"FIR impulse-response fit (%), {args.systems} random 30th-order systems, N={args.n_samples}, SNR 10, n={args.taps}")
    for col in ("method", "mean fit", "median fit", "min fit", "s / fit"):
        table.add_column(col, justify="right")
    for name in methods:
        f = np.array(fits[name])
        table.add_row(name, f"{f.mean():.1f}", f"{np.median(f):.1f}", f"{f.min():.1f}", f"{times[name] / args.systems:.3f}")
    Console().print(table)
    diff = np.array(fits["TC"]) - np.array(fits["LS"])
    if gaps:
        gaps_a = np.array(gaps)
        print(f"TC marginal likelihood vs a {args.grid}x{args.grid} (lambda, beta) grid: optimiser worse by > 0.1 on "
              f"{int((gaps_a > 0.1).sum())}/{gaps_a.size} systems (largest gap {gaps_a.max():.3g}); "
              f"beta pinned at a bound on {on_bound}/{gaps_a.size}")
    print(
        f"TC minus LS: mean {diff.mean():.1f} points, TC better on {int((diff > 0).sum())}/{diff.size} systems, "
        f"paired one-sided t-test p = {stats.ttest_rel(fits['TC'], fits['LS'], alternative='greater').pvalue:.1e}"
    )


def grid_gap(model, u, y, taps, n_grid):
    """Best log marginal likelihood on a dense (lambda, beta) grid (same noise variance) minus the optimiser's."""
    from mixtune.sysid import TC
    from mixtune.sysid.linear import MarginalLikelihood, kernel_factor, regressors

    ml = MarginalLikelihood(regressors(u, y, 0, taps, 1), y)
    s2, k = model.noise_variance_, TC()
    best = -np.inf
    for lam in np.geomspace(1e-6, 1e8, n_grid) * max(np.var(y), 1e-12):
        for beta in np.linspace(0.01, 0.995, n_grid):
            best = max(best, -0.5 * ml.neg2loglik(kernel_factor(k.matrix(taps, {"lambda": lam, "beta": beta})), s2))
    return best - model.log_marginal_likelihood_


if __name__ == "__main__":
    main()
