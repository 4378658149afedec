"""Speed of the kernel-based FIR fit: QR formulation vs a naive likelihood.

TC kernel, n = 100 taps, N = 10 000 samples. "Ours" factorises [Phi Y] once,
then each marginal-likelihood evaluation costs O(n^3); the naive peer re-solves
the N x n system at every evaluation (O(N n^2)). Both give the same value.

    python benchmarks/sysid_speed.py [--n-samples 10000] [--taps 100]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.linalg import qr
from scipy.signal import lfilter
from threadpoolctl import threadpool_limits

from mixtune.sysid import FIR, TC, MarginalLikelihood, regressors
from mixtune.sysid.linear import kernel_factor


def naive_neg2loglik(phi, y, lfac, sigma2):
    """-2 log ML recomputed from the full N x n regressor (no precomputation)."""
    nn, n = phi.shape
    m = np.vstack([np.column_stack([phi @ lfac, y]), np.column_stack([np.sqrt(sigma2) * np.eye(n), np.zeros(n)])])
    s = qr(m, mode="r")[0]
    logdet = (nn - n) * np.log(sigma2) + 2 * np.sum(np.log(np.abs(np.diag(s[:n, :n]))))
    return nn * np.log(2 * np.pi) + logdet + s[n, n] ** 2 / sigma2


def timeit(fn, repeat):
    t0 = time.perf_counter()
    for _ in range(repeat):
        out = fn()
    return (time.perf_counter() - t0) / repeat, out


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--n-samples", type=int, default=10_000)
    p.add_argument("--taps", type=int, default=100)
    p.add_argument("--repeat", type=int, default=20)
    args = p.parse_args()
    rng = np.random.default_rng(0)
    u = rng.standard_normal(args.n_samples)
    y = lfilter([0, 1.0, 0.5], [1, -1.5, 0.7], u) + 0.3 * rng.standard_normal(u.size)
    with threadpool_limits(1):
        t_fit, m = timeit(lambda: FIR(n=args.taps, kernel="tc").fit(u, y), 3)
        phi = regressors(u, y, 0, args.taps, 1)
        lfac = kernel_factor(TC().matrix(args.taps, m.hyperparameters_))
        s2 = m.noise_variance_
        t_setup, ml = timeit(lambda: MarginalLikelihood(phi, y), 3)
        t_ours, v_ours = timeit(lambda: ml.neg2loglik(lfac, s2), args.repeat)
        t_naive, v_naive = timeit(lambda: naive_neg2loglik(phi, y, lfac, s2), max(args.repeat // 4, 2))
    print(f"TC FIR n={args.taps}, N={args.n_samples} (1 BLAS thread)")
    print(f"  full fit (multi-start ML search + posterior): {t_fit:.3f} s")
    print(f"  one pass over the data (QR of [Phi Y]):       {t_setup * 1e3:.1f} ms")
    print(f"  likelihood evaluation, ours:                   {t_ours * 1e3:.2f} ms")
    print(f"  likelihood evaluation, naive (N x n each time): {t_naive * 1e3:.2f} ms")
    print(f"  ratio naive / ours: {t_naive / t_ours:.1f}x   (values agree to {abs(v_ours - v_naive) / abs(v_naive):.1e} rel.)")


if __name__ == "__main__":
    main()
