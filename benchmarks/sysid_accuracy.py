"""Impulse-response fit of kernel-based FIR (TC, DC, DI) vs plain least squares.

Random stable 30th-order systems, white-noise input, FIR of n = 100 taps;
fit = 100 * (1 - |g - g_hat| / |g - mean(g)|) over 100 taps. The TC optimum is
checked against a dense (lambda, beta) likelihood grid on every system.

    python benchmarks/sysid_accuracy.py [--systems 30] [--n-samples 500] [--snr 10]
        [--r-min 0.3] [--slow-pole 0.98] [--grid 40]

`mixtune bench --only sysid-accuracy` runs the four settings of ``mixtune.bench.sysid.ACCURACY_CASES``.
"""

from __future__ import annotations

import argparse

import numpy as np
from rich.console import Console
from rich.table import Table
from scipy import stats

from mixtune.bench.sysid import accuracy_table


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--systems", type=int, default=30)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--n-samples", type=int, default=500)
    p.add_argument("--taps", type=int, default=100)
    p.add_argument("--snr", type=float, default=10.0)
    p.add_argument("--r-min", type=float, default=0.3, help="smallest pole modulus (0 = poles spread over the disk)")
    p.add_argument("--slow-pole", type=float, default=None, help="modulus of one pole pair near the unit circle (e.g. 0.98)")
    p.add_argument("--grid", type=int, default=40, help="points per axis of the TC likelihood grid check (0 = skip)")
    a = p.parse_args()
    res = accuracy_table(a.systems, a.seed, a.n_samples, a.taps, a.snr, a.r_min, a.slow_pole, a.grid)
    fits = res["fits"]
    table = Table(title=f"FIR impulse-response fit (%), {a.systems} random 30th-order systems, N={a.n_samples}, "
                        f"SNR {a.snr:g}, n={a.taps}" + (f", a pole pair at |z| = {a.slow_pole}" if a.slow_pole else ""))
    for col in ("method", "mean fit", "median fit", "min fit", "s / fit"):
        table.add_column(col, justify="right")
    for name, f in fits.items():
        table.add_row(name, f"{f.mean():.1f}", f"{np.median(f):.1f}", f"{f.min():.1f}", f"{res['seconds_per_fit'][name]:.3f}")
    Console().print(table)
    gaps = res["grid_gaps"]
    if gaps.size:
        print(f"TC marginal likelihood vs a {a.grid}x{a.grid} (lambda, beta) grid: optimiser worse by > 0.1 on "
              f"{int((gaps > 0.1).sum())}/{gaps.size} systems (largest gap {gaps.max():.3g}); "
              f"beta pinned at a bound on {res['beta_on_bound']}/{gaps.size}")
    diff = fits["TC"] - fits["LS"]
    print(f"TC minus LS: mean {diff.mean():.1f} points, TC better on {int((diff > 0).sum())}/{diff.size} systems, "
          f"paired one-sided t-test p = {stats.ttest_rel(fits['TC'], fits['LS'], alternative='greater').pvalue:.1e}")


if __name__ == "__main__":
    main()
