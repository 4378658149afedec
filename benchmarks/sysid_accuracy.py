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


def random_system(order: int, rng: np.random.Generator):
    """A random stable SISO system of the given order (poles in |z| <= 0.95), strictly proper."""
    n_pairs = order // 2
    rad = rng.uniform(0.3, 0.95, n_pairs)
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
    args = p.parse_args()
    rng = np.random.default_rng(args.seed)
    methods = {"TC": "tc", "DC": "dc", "DI": "di", "LS": None}
    fits = {k: [] for k in methods}
    times = {k: 0.0 for k in methods}
    imp = np.eye(1, args.taps)[0]
    with threadpool_limits(1):
        for _ in range(args.systems):
            num, den = random_system(30, rng)
            g = lfilter(num, den, imp)
            u = rng.standard_normal(args.n_samples)
            y0 = lfilter(num, den, u)
            y = y0 + np.sqrt(np.var(y0) / 10.0) * rng.standard_normal(u.size)
            for name, kern in methods.items():
                t0 = time.perf_counter()
                m = FIR(n=args.taps, kernel=kern).fit(u, y)
                times[name] += time.perf_counter() - t0
                fits[name].append(fit_percent(g, m.impulse_response(args.taps)))
    table = Table(title=f"FIR impulse-response fit (%), {args.systems} random 30th-order systems, N={args.n_samples}, SNR 10, n={args.taps}")
    for col in ("method", "mean fit", "median fit", "min fit", "s / fit"):
        table.add_column(col, justify="right")
    for name in methods:
        f = np.array(fits[name])
        table.add_row(name, f"{f.mean():.1f}", f"{np.median(f):.1f}", f"{f.min():.1f}", f"{times[name] / args.systems:.3f}")
    Console().print(table)
    diff = np.array(fits["TC"]) - np.array(fits["LS"])
    print(
        f"TC minus LS: mean {diff.mean():.1f} points, TC better on {int((diff > 0).sum())}/{diff.size} systems, "
        f"paired one-sided t-test p = {stats.ttest_rel(fits['TC'], fits['LS'], alternative='greater').pvalue:.1e}"
    )


if __name__ == "__main__":
    main()
