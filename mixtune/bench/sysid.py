"""Kernel identification: speed of the fits, and accuracy against least squares and a likelihood grid."""

from __future__ import annotations

import numpy as np
from scipy.linalg import cholesky, qr
from scipy.optimize import minimize
from scipy.signal import lfilter
from threadpoolctl import threadpool_limits

from ..sysid import ARX, FIR, TC, MarginalLikelihood, regressors
from ..sysid.linear import kernel_factor
from . import Figure, timed

__all__ = ["speed", "accuracy", "random_system", "fit_percent", "textbook_tc_fit", "grid_gap", "accuracy_table"]


def textbook_tc_fit(u, y, n: int):
    """An independent implementation of the same estimator (TC FIR, noise variance from least
    squares, empirical Bayes): one QR of ``[Phi Y]``, the square-root likelihood of Chen & Ljung
    (2013) with a Cholesky factor of ``K``, Nelder-Mead from ``beta = 0.9`` and the ridge scale.
    Returns ``(log marginal likelihood, lambda, beta)``."""
    phi = regressors(u, y, 0, n, 1)
    nn = y.size
    r = qr(np.column_stack([phi, y]), mode="r")[0]
    r1, r2, r3 = r[:n, :n], r[:n, n], r[n, n]
    sigma2 = r3**2 / (nn - n)
    k_idx = np.arange(1, n + 1)
    mx = np.maximum.outer(k_idx, k_idx)

    def neg2(z):
        lam, beta = np.exp(z[0]), 1.0 / (1.0 + np.exp(-z[1]))
        k = lam * beta**mx
        lf = cholesky(k + 1e-12 * lam * np.eye(n), lower=True)
        s = qr(np.vstack([np.column_stack([r1 @ lf, r2]), np.column_stack([np.sqrt(sigma2) * np.eye(n), np.zeros(n)])]), mode="r")[0]
        logdet = (nn - n) * np.log(sigma2) + 2 * np.sum(np.log(np.abs(np.diag(s[:n, :n]))))
        return nn * np.log(2 * np.pi) + logdet + (r3**2 + s[n, n] ** 2) / sigma2

    theta_ls = np.linalg.solve(r1, r2)
    z0 = np.array([np.log(max(np.mean(theta_ls**2), 1e-8)), np.log(0.9 / 0.1)])
    res = minimize(neg2, z0, method="Nelder-Mead", options={"xatol": 1e-4, "fatol": 1e-6})
    return -0.5 * res.fun, float(np.exp(res.x[0])), float(1 / (1 + np.exp(-res.x[1])))


def naive_neg2loglik(phi, y, lfac, sigma2):
    """-2 log ML recomputed from the full N x n regressor (no precomputation)."""
    nn, n = phi.shape
    m = np.vstack([np.column_stack([phi @ lfac, y]), np.column_stack([np.sqrt(sigma2) * np.eye(n), np.zeros(n)])])
    s = qr(m, mode="r")[0]
    logdet = (nn - n) * np.log(sigma2) + 2 * np.sum(np.log(np.abs(np.diag(s[:n, :n]))))
    return nn * np.log(2 * np.pi) + logdet + s[n, n] ** 2 / sigma2


def speed(full: bool = False, n_samples: int = 10_000, taps: int = 100) -> list[Figure]:
    """TC/DC FIR (n = 100) and ARX(10,10) TC fits on N = 10 000 samples, one BLAS thread."""
    rng = np.random.default_rng(0)
    u = rng.standard_normal(n_samples)
    y = lfilter([0, 1.0, 0.5], [1, -1.5, 0.7], u) + 0.3 * rng.standard_normal(u.size)
    rep = 5 if full else 2
    b = "sysid-speed"
    with threadpool_limits(1):
        FIR(n=taps, kernel="tc").fit(u, y)  # warm-up (imports, first BLAS calls)
        t_tc, m = timed(lambda: FIR(n=taps, kernel="tc").fit(u, y), rep)
        t_peer, (_, lam_p, beta_p) = timed(lambda: textbook_tc_fit(u, y, taps), max(rep // 2, 1))
        # the peer's optimum under the exact likelihood (its own value carries a Cholesky jitter)
        lml_peer = FIR(n=taps, kernel="tc", hyperparameters={"lambda": lam_p, "beta": beta_p}).fit(u, y).log_marginal_likelihood_
        t_dc, _ = timed(lambda: FIR(n=taps, kernel="dc").fit(u, y), rep)
        t_arx, _ = timed(lambda: ARX(na=10, nb=10, kernel="tc").fit(u, y), rep)
        phi = regressors(u, y, 0, taps, 1)
        lfac = kernel_factor(TC().matrix(taps, m.hyperparameters_))
        ml = MarginalLikelihood(phi, y)
        t_eval, v_ours = timed(lambda: ml.neg2loglik(lfac, m.noise_variance_), 20)
        t_naive, v_naive = timed(lambda: naive_neg2loglik(phi, y, lfac, m.noise_variance_), 3)
    size = f"n={taps}, N={n_samples}"
    return [
        Figure(b, f"TC FIR fit ({size})", t_tc, "s", "textbook TC fit (QR once, Chen-Ljung square-root likelihood, "
               "Nelder-Mead)", t_peer, t_peer / t_tc, 0.1,
               notes={"log_ml": m.log_marginal_likelihood_, "log_ml_peer": lml_peer,
                      "lambda": m.hyperparameters_["lambda"], "beta": m.hyperparameters_["beta"],
                      "lambda_peer": lam_p, "beta_peer": beta_p}),
        Figure(b, f"DC FIR fit ({size})", t_dc, "s", "TC FIR fit", t_tc, t_tc / t_dc, 0.5),
        Figure(b, f"ARX(10,10) TC fit (N={n_samples})", t_arx, "s", "TC FIR fit", t_tc, t_tc / t_arx, 0.2),
        Figure(b, "likelihood evaluation after one pass", t_eval, "s", "naive evaluation (N x n QR each time)",
               t_naive, t_naive / t_eval, notes={"relative_difference": abs(v_ours - v_naive) / abs(v_naive)}),
    ]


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


def fit_percent(g, g_hat):
    return 100.0 * (1.0 - np.linalg.norm(g - g_hat) / np.linalg.norm(g - g.mean()))


def grid_gap(model, u, y, taps, n_grid):
    """Best log marginal likelihood on a dense (lambda, beta) grid (same noise variance) minus the optimiser's."""
    ml = MarginalLikelihood(regressors(u, y, 0, taps, 1), y)
    s2, k = model.noise_variance_, TC()
    best = -np.inf
    for beta in np.linspace(0.01, 0.995, n_grid):
        unit = k.matrix(taps, {"lambda": 1.0, "beta": beta})
        lams = np.geomspace(1e-6, 1e8, n_grid) * max(np.var(y), 1e-12)
        vals = ml.neg2loglik_path(unit, s2, lams)
        bad = ~np.isfinite(vals)  # the Cholesky form failed: the square-root form there
        for i in np.flatnonzero(bad):
            vals[i] = ml.neg2loglik(kernel_factor(lams[i] * unit), s2)
        best = max(best, -0.5 * np.min(vals))
    return best - model.log_marginal_likelihood_


def accuracy_table(systems=30, seed=0, n_samples=500, taps=100, snr=10.0, r_min=0.3, slow_pole=None, grid=40,
                   methods=None):
    """Fits of TC/DC/DI/LS on random 30th-order systems and the TC optimiser's gap to a likelihood grid."""
    import time

    rng = np.random.default_rng(seed)
    methods = methods or {"TC": "tc", "DC": "dc", "DI": "di", "LS": None}
    fits = {k: [] for k in methods}
    times = {k: 0.0 for k in methods}
    gaps, on_bound = [], 0
    imp = np.eye(1, taps)[0]
    with threadpool_limits(1):
        for _ in range(systems):
            num, den = random_system(30, rng, r_min=r_min, slow=slow_pole)
            g = lfilter(num, den, imp)
            u = rng.standard_normal(n_samples)
            y0 = lfilter(num, den, u)
            y = y0 + np.sqrt(np.var(y0) / snr) * rng.standard_normal(u.size)
            for name, kern in methods.items():
                t0 = time.perf_counter()
                m = FIR(n=taps, kernel=kern).fit(u, y)
                times[name] += time.perf_counter() - t0
                fits[name].append(fit_percent(g, m.impulse_response(taps)))
                if name == "TC" and grid:
                    gaps.append(grid_gap(m, u, y, taps, grid))
                    on_bound += not 2e-6 < m.hyperparameters_["beta"] < 1 - 1e-6
    return {"fits": {k: np.array(v) for k, v in fits.items()}, "seconds_per_fit": {k: v / systems for k, v in times.items()},
            "grid_gaps": np.array(gaps), "beta_on_bound": on_bound}


#: The accuracy settings: (label, keyword arguments of accuracy_table).
ACCURACY_CASES = (
    ("N=500 SNR 10", {"n_samples": 500, "snr": 10.0}),
    ("N=500 SNR 10, poles over the disk", {"n_samples": 500, "snr": 10.0, "r_min": 0.0}),
    ("N=210 SNR 1", {"n_samples": 210, "snr": 1.0}),
    ("N=500 SNR 1, a pole pair at |z| = 0.98", {"n_samples": 500, "snr": 1.0, "slow_pole": 0.98}),
)


def accuracy(full: bool = False) -> list[Figure]:
    """Mean impulse-response fit of TC vs LS and the number of systems where the TC optimiser is more than
    0.1 below the best point of a dense likelihood grid (target: none)."""
    systems, grid = (30, 40) if full else (6, 20)
    out = []
    for label, kw in ACCURACY_CASES:
        res = accuracy_table(systems=systems, grid=grid, methods={"TC": "tc", "LS": None}, **kw)
        f = res["fits"]
        gaps = res["grid_gaps"]
        out.append(Figure("sysid-accuracy", f"TC mean fit, {label}", float(f["TC"].mean()), "%", "least squares",
                          float(f["LS"].mean()), None, notes={"systems": systems, "tc_better": int((f["TC"] > f["LS"]).sum())}))
        out.append(Figure("sysid-accuracy", f"TC below the {grid}x{grid} grid optimum by > 0.1, {label}",
                          int((gaps > 0.1).sum()), "systems", None, None, None, 0,
                          notes={"systems": systems, "largest_gap": float(gaps.max())}))
    return out
