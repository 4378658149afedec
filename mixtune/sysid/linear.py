"""FIR and ARX estimation: least squares and kernel-based PEM, Eqs. (3.34)-(3.41).

The kernel-based estimate is the posterior of the linear regression
``Y = Phi theta + E``, ``theta ~ N(0, K(eta))``, ``E ~ N(0, sigma2 I)``, with the
hyperparameters ``eta`` chosen by maximising the marginal likelihood
(empirical Bayes). The likelihood uses the QR formulation of Chen & Ljung
(2013): one QR factorisation of ``[Phi Y]`` over the data, after which each
evaluation costs ``O(n^3)`` whatever the number of samples ``N``.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import LinAlgError, cho_solve, cholesky, qr, solve_triangular
from scipy.linalg.lapack import dtrcon
from scipy.optimize import minimize

from .._validation import check_io, check_order, check_positive
from ._polynomial import Orders
from .base import PolynomialEstimator, psd_factor
from .kernels import Kernel, get_kernel
from ..errors import MixtuneError

__all__ = ["FIR", "ARX", "regressors", "MarginalLikelihood", "kernel_factor"]


def regressors(u: np.ndarray, y: np.ndarray, na: int, nb: int, nk: int) -> np.ndarray:
    """Regression matrix of ``y(t) = -a_1 y(t-1) ... + b_0 u(t-nk) + ... + e(t)``.

    Zero initial conditions (pre-windowing): samples before ``t = 0`` are 0.
    Returns ``Phi`` of shape ``N x (na + nb)``.
    """
    n = u.size
    phi = np.zeros((n, na + nb))
    for i in range(1, min(na, n - 1) + 1):
        phi[i:, i - 1] = -y[: n - i]
    for j in range(nb):
        lag = nk + j
        if lag < n:
            phi[lag:, na + j] = u[: n - lag] if lag > 0 else u
    return phi


def check_identifiable(u: np.ndarray, y: np.ndarray, na: int, nb: int, nk: int) -> None:
    """Refuse data that cannot identify ``nb`` input taps: a delay as long as the data,
    values whose squares overflow, an input that is not persistently exciting of order ``nb``."""
    n = u.size
    if nk >= n:
        raise MixtuneError(f"the input delay nk = {nk} is not shorter than the data ({n} samples); "
                           "use a smaller delay (--nk) or more data")
    for name, x in (("u", u), ("y", y)):
        i = int(np.argmax(np.abs(x)))
        if abs(x[i]) > 1e100:
            raise MixtuneError(f"`{name}` holds {x[i]:.3g} (sample {i}), whose square overflows the regressors; "
                               "remove the outlier or rescale the signal")
    first = nk + nb - 1  # first sample with every input lag inside the data
    if nb > 1 and n - first >= nb:
        block = np.column_stack([u[first - nk - j : n - nk - j] for j in range(nb)])
        # The Gram matrix's eigenvalues settle a clearly full rank at a fraction of an SVD's cost;
        # only a doubtful case (singular values below 1e-5 of the largest) gets the exact test.
        eig = np.linalg.eigvalsh(block.T @ block)
        if eig[-1] > 0 and eig[0] > 1e-10 * eig[-1]:
            return
        sv = np.linalg.svd(block, compute_uv=False)
        rank = int(np.sum(sv > 1e-8 * sv[0])) if sv[0] > 0 else 0
        if rank < nb:
            raise MixtuneError(
                f"the input is not persistently exciting of order {nb}: its {nb} lagged copies span only {rank} "
                "dimension(s) (a constant or too regular input); use white noise or a PRBS, or lower nb/n")


#: Multipliers of the ridge-based lambda scale on the coarse start grid of the likelihood search.
_LAMBDA_MULTIPLIERS = 10.0 ** np.arange(-4.0, 9.0)
#: Best grid points refined by L-BFGS-B.
_N_REFINED = 3

#: ``L`` with ``L L^T = K``; the kernel may be singular (``beta`` near 1), no jitter needed.
kernel_factor = psd_factor


class MarginalLikelihood:
    """Marginal likelihood of ``Y ~ N(0, Phi K Phi^T + sigma2 I)`` after one pass over the data.

    Parameters
    ----------
    phi : ndarray, shape ``N x n``
    y : ndarray, shape ``N``
    """

    #: Below this reciprocal condition number of ``R1`` the Gram shortcut is not used.
    GRAM_RCOND = 1e-4

    def __init__(self, phi: np.ndarray, y: np.ndarray):
        self.n_samples, self.n_params = phi.shape
        n = self.n_params
        data = np.column_stack([phi, y])
        r = self._gram_factor(data) if self.n_samples > n + 1 else None
        if r is None:
            r = qr(data, mode="r", check_finite=False)[0]
        rr = np.zeros((n + 1, n + 1))
        rr[: r.shape[0]] = r[: n + 1]
        self.r1 = rr[:n, :n]
        self.r2 = rr[:n, n]
        self.r3 = rr[n, n]
        self.yty = float(y @ y)

    @classmethod
    def _gram_factor(cls, data: np.ndarray) -> np.ndarray | None:
        """``R`` of ``[Phi Y]`` as the Cholesky factor of its Gram matrix, several times cheaper
        than Householder QR, when that is as accurate: ``R1`` well conditioned (``rcond``
        above :attr:`GRAM_RCOND`, so the squared condition costs at most 1e-8 relative) and
        the residual ``r3`` not a tiny difference of large numbers. ``None`` otherwise."""
        gram = data.T @ data
        try:
            r = cholesky(gram, check_finite=False)
        except LinAlgError:
            return None
        n = data.shape[1] - 1
        rcond, info = dtrcon(r[:n, :n], norm="1", uplo="U", diag="N")
        if info != 0 or rcond < cls.GRAM_RCOND or r[n, n] ** 2 < 1e-6 * gram[n, n]:
            return None
        return r

    def neg2loglik_path(self, k: np.ndarray, sigma2: float, multipliers) -> np.ndarray:
        """``-2 log p(Y | c K, sigma2)`` for every multiplier ``c`` (one product ``R1 K R1^T``
        for all of them: the start grid of the likelihood search). ``inf`` where ``S`` is not
        numerically positive definite."""
        n, nn = self.n_params, self.n_samples
        a = self.r1 @ k @ self.r1.T
        out = np.full(len(multipliers), np.inf)
        for i, c in enumerate(multipliers):
            s = c * a
            s[np.diag_indices(n)] += sigma2
            try:
                ch = cholesky(s, lower=True, check_finite=False)
            except LinAlgError:
                continue
            x = solve_triangular(ch, self.r2, lower=True, check_finite=False)
            logdet = (nn - n) * np.log(sigma2) + 2.0 * np.sum(np.log(np.diag(ch)))
            out[i] = nn * np.log(2 * np.pi) + logdet + self.r3**2 / sigma2 + x @ x
        return out

    def _solve(self, lfac: np.ndarray, sigma2: float):
        n = self.n_params
        m = np.zeros((2 * n, n + 1))
        m[:n, :n] = self.r1 @ lfac
        m[:n, n] = self.r2
        m[n:, :n] = np.sqrt(sigma2) * np.eye(n)
        s = qr(m, mode="r", check_finite=False)[0]
        return s[:n, :n], s[:n, n], (s[n, n] if s.shape[0] > n else 0.0)

    def neg2loglik(self, lfac: np.ndarray, sigma2: float) -> float:
        """``-2 log p(Y | K = L L^T, sigma2)``."""
        s1, _, s3 = self._solve(lfac, sigma2)
        n, nn = self.n_params, self.n_samples
        logdet = (nn - n) * np.log(sigma2) + 2.0 * np.sum(np.log(np.abs(np.diag(s1))))
        quad = (self.r3**2 + s3**2) / sigma2
        return float(nn * np.log(2 * np.pi) + logdet + quad)

    def neg2loglik_grad(self, k: np.ndarray, sigma2: float, *, noise_grad: bool = False):
        """``-2 log p(Y | K, sigma2)`` and its derivatives, from the prior covariance itself.

        In the basis of the QR factorisation, ``Phi K Phi^T + sigma2 I`` is block diagonal:
        ``S = R1 K R1^T + sigma2 I_n`` and ``sigma2 I_(N-n)``. One Cholesky factor of ``S``
        (no square root of ``K``) gives the value, the derivative with respect to every entry
        of ``K``, ``W - b b^T`` with ``W = R1^T S^-1 R1`` and ``b = R1^T S^-1 r2``, and, when
        ``noise_grad``, the derivative with respect to ``sigma2``.

        Returns ``(value, dK, dsigma2)`` (``dsigma2`` is ``None`` unless asked), or ``None``
        when ``S`` is not numerically positive definite (use :meth:`neg2loglik` there).
        """
        n, nn = self.n_params, self.n_samples
        s = self.r1 @ k @ self.r1.T
        s[np.diag_indices(n)] += sigma2
        try:
            c = cholesky(s, lower=True, check_finite=False)
        except LinAlgError:
            return None
        x = solve_triangular(c, np.column_stack([self.r1, self.r2]), lower=True, check_finite=False)
        xr, xa = x[:, :n], x[:, n]
        logdet = (nn - n) * np.log(sigma2) + 2.0 * np.sum(np.log(np.diag(c)))
        value = float(nn * np.log(2 * np.pi) + logdet + self.r3**2 / sigma2 + xa @ xa)
        b = xr.T @ xa
        dk = xr.T @ xr - np.outer(b, b)
        dsigma2 = None
        if noise_grad:
            a = cho_solve((c, True), self.r2, check_finite=False)
            cinv = solve_triangular(c, np.eye(n), lower=True, check_finite=False)
            dsigma2 = float((nn - n) / sigma2 + np.sum(cinv**2) - self.r3**2 / sigma2**2 - a @ a)
        return value, dk, dsigma2

    def posterior(self, lfac: np.ndarray, sigma2: float) -> tuple[np.ndarray, np.ndarray]:
        """Posterior mean and covariance of ``theta``."""
        s1, s2, _ = self._solve(lfac, sigma2)
        mean = lfac @ solve_triangular(s1, s2)
        w = solve_triangular(s1, lfac.T, trans="T")
        return mean, sigma2 * (w.T @ w)


def _central_difference(fun, z, h=1e-6):
    grad = np.zeros(len(z))
    for i in range(len(z)):
        e = np.zeros(len(z))
        e[i] = h
        grad[i] = (fun(z + e) - fun(z - e)) / (2 * h)
    return grad


class _LinearRegressionEstimator(PolynomialEstimator):
    """FIR/ARX by (regularised) least squares."""

    def _blocks(self, orders: Orders) -> list[int]:
        """Sizes of the parameter blocks that get their own kernel."""
        raise NotImplementedError

    def _lambda_scale(self, ml: MarginalLikelihood, blocks) -> list[float]:
        # Ridge estimate for the scale of the initial lambda of each block.
        n = ml.n_params
        g = ml.r1.T @ ml.r1
        ridge = 1e-6 * (np.trace(g) / max(n, 1) + 1e-12)
        theta = np.linalg.solve(g + ridge * np.eye(n), ml.r1.T @ ml.r2)
        out, start = [], 0
        for size in blocks:
            out.append(float(max(np.mean(theta[start : start + size] ** 2), 1e-8)))
            start += size
        return out

    def fit(self, u, y):
        """Estimate the model from input ``u`` and output ``y``; returns ``self``.

        ``u`` and ``y`` may also be lists of records (experiments each run from rest):
        their regressors are stacked, each with its own zero initial conditions, which is
        exact where concatenating the signals would not be.
        """
        orders = self._validated_orders()
        kernel = get_kernel(self.kernel)
        n = orders.n_params
        if n == 0:
            raise MixtuneError("the model has no parameters; set a positive order (n or nb)")
        if isinstance(u, (list, tuple)) and len(u) and np.ndim(u[0]) == 1:
            if not isinstance(y, (list, tuple)) or len(y) != len(u):
                raise MixtuneError(f"{len(u)} input records need as many output records, got {type(y).__name__}")
            recs = [check_io(ui, yi, min_length=1) for ui, yi in zip(u, y)]
            u, y = [r[0] for r in recs], [r[1] for r in recs]
            uc, yc = np.concatenate(u), np.concatenate(y)
            check_io(uc, yc, min_length=2)
            check_identifiable(uc, yc, orders.na, orders.nb, orders.nk)
            phi = np.vstack([regressors(ui, yi, orders.na, orders.nb, orders.nk) for ui, yi in zip(u, y)])
            if len(u) == 1:
                u, y = u[0], y[0]
        else:
            u, y = check_io(u, y, min_length=2)
            check_identifiable(u, y, orders.na, orders.nb, orders.nk)
            uc, yc = u, y
            phi = regressors(u, y, orders.na, orders.nb, orders.nk)
        if not np.any(phi):
            raise MixtuneError(
                f"all regressors are zero: the delay nk={orders.nk} is not shorter than the "
                f"{u.size} samples, or the input is identically zero; use a smaller nk or more data"
            )
        nv = self.noise_variance
        self.warnings_ = []
        if kernel is None:
            return self._fit_ls(orders, phi, u, y, yc, nv)
        return self._fit_kernel(orders, kernel, phi, u, y, yc, nv)

    def _ls_noise_variance(self, ml, phi, y, n):
        nn = y.size
        if nn <= n:
            raise MixtuneError(
                f"the least-squares noise variance needs more than {n} samples (one per parameter) "
                f"but the data have {nn}; estimate it with the hyperparameters (noise_variance='ml', "
                "CLI --noise-variance ml), give its value, or lower the orders"
            )
        d = np.abs(np.diag(ml.r1))
        if d.min() > 1e-10 * d.max():  # full rank: the residual is the last entry of the QR of [Phi Y]
            return float(ml.r3**2 / (nn - n))
        theta, *_ = np.linalg.lstsq(phi, y, rcond=None)
        return float(np.sum((y - phi @ theta) ** 2) / (nn - n))

    def _fit_ls(self, orders, phi, u, y, yc, nv):
        n = orders.n_params
        if yc.size <= n:
            raise MixtuneError(
                f"{self.model_name.upper()} with {n} parameters needs more than {n} samples for least "
                f"squares but the data have {yc.size}; lower the orders or use a kernel (kernel='tc')"
            )
        self.kernel_name_ = "none"
        theta, _, rank, _ = np.linalg.lstsq(phi, yc, rcond=None)
        if rank < n:
            raise MixtuneError(
                f"the regressors are rank deficient (rank {rank} < {n} parameters): the input is not "
                "persistently exciting for these orders; use a richer input, lower orders or a kernel"
            )
        sigma2 = float(np.sum((yc - phi @ theta) ** 2) / (yc.size - n)) if nv in ("ls", "ml") else check_positive(nv, "noise_variance")
        cov = sigma2 * np.linalg.inv(phi.T @ phi)
        self.jitter_ = 0.0
        return self._finish(orders, theta, cov, sigma2, u, y)

    def _fit_kernel(self, orders, kernel: Kernel, phi, u, y, yc, nv):
        self.kernel_name_ = kernel.name
        blocks = self._blocks(orders)
        ml = MarginalLikelihood(phi, yc)
        joint = nv == "ml"
        if nv == "ls":
            sigma2 = self._ls_noise_variance(ml, phi, yc, orders.n_params)
        elif joint:
            sigma2 = None
        else:
            sigma2 = check_positive(nv, "noise_variance")
        if sigma2 is not None and sigma2 <= 0:
            raise MixtuneError("the least-squares fit is exact (zero residual); pass noise_variance explicitly")
        n_hyp = len(kernel.param_names)

        def unpack(z):
            params, start = [], 0
            for _ in blocks:
                params.append(kernel.from_unconstrained(z[start : start + n_hyp]))
                start += n_hyp
            s2 = float(np.exp(z[start])) if joint else sigma2
            return params, s2

        def factor(params):
            lf = np.zeros((orders.n_params, orders.n_params))
            start = 0
            for size, p in zip(blocks, params):
                lf[start : start + size, start : start + size] = kernel_factor(kernel.matrix(size, p))
                start += size
            return lf

        def robust(z):
            # the square-root (QR) form: finite wherever the likelihood is
            params, s2 = unpack(z)
            val = ml.neg2loglik(factor(params), s2)
            return val if np.isfinite(val) else 1e300

        def value_grad(z):
            """The objective and its gradient in z (None for a kernel without derivatives)."""
            params, s2 = unpack(z)
            k = np.zeros((orders.n_params, orders.n_params))
            dks, start = [], 0
            for size, p in zip(blocks, params):
                sl = slice(start, start + size)
                k[sl, sl], grads = kernel.matrix_and_grads(size, p)
                dks = None if grads is None or dks is None else dks + [(sl, g) for g in grads]
                start += size
            res = ml.neg2loglik_grad(k, s2, noise_grad=joint)
            if res is None:  # S is not numerically positive definite: the robust value, a numerical slope
                return robust(z), _central_difference(robust, z) if dks is not None else None
            val, dk, ds = res
            if dks is None:
                return val, None
            grad = [float(np.sum(dk[sl, sl] * d)) for sl, d in dks] + ([ds * s2] if joint else [])
            return val, np.array(grad)

        analytic = kernel.matrix_and_grads(1, kernel.from_unconstrained(np.zeros(n_hyp)))[1] is not None

        def refine(fun_grad, z0, bounds=None, scale=1.0):
            """L-BFGS-B on ``fun_grad / scale``, with the analytic gradient where the kernel has one."""
            if analytic:
                def f(z):
                    val, g = fun_grad(z)
                    return val / scale, g / scale
                return minimize(f, z0, jac=True, method="L-BFGS-B", bounds=bounds)
            return minimize(lambda z: fun_grad(z)[0] / scale, z0, method="L-BFGS-B", bounds=bounds)

        scales = self._lambda_scale(ml, blocks)
        var_y = float(np.var(yc)) + 1e-12
        fixed = self.hyperparameters
        if fixed is not None:
            params = [kernel.validate(fixed)] * len(blocks) if isinstance(fixed, dict) else [kernel.validate(p) for p in fixed]
            if len(params) != len(blocks):
                raise MixtuneError(f"expected {len(blocks)} hyperparameter sets (one per block), got {len(params)}")
            z_best = np.concatenate([kernel.to_unconstrained(p) for p in params] + ([np.log([0.1 * var_y])] if joint else []))
            if joint:
                def noise_only(s):
                    val, g = value_grad(np.concatenate([z_best[:-1], s]))
                    return val, (None if g is None else g[-1:])
                res = refine(noise_only, z_best[-1:])
                z_best = np.concatenate([z_best[:-1], res.x])
        else:
            bounds = []
            for sc in scales:
                bounds += [(np.log(sc) - 30, np.log(sc) + 30), (-14.0, 20.0)] + ([(-4.0, 4.0)] if n_hyp == 3 else [])
            if joint:
                bounds.append((np.log(var_y) - 35, np.log(var_y) + 5))
            # A coarse grid first: from a poor start, L-BFGS-B's first step can jump to a corner of the
            # box where the likelihood is flat and stop there (beta -> 0, lambda huge: least squares).
            grid = []
            s2_grid = 0.1 * var_y if joint else sigma2
            for start in kernel.starts(1.0):
                # lambda scales K: one product R1 K R1^T per start serves every multiplier
                z_unit = [kernel.to_unconstrained({**start, "lambda": sc}) for sc in scales]
                k_unit = np.zeros((orders.n_params, orders.n_params))
                pos = 0
                for size, z in zip(blocks, z_unit):
                    k_unit[pos : pos + size, pos : pos + size] = kernel.matrix(size, kernel.from_unconstrained(z))
                    pos += size
                values = ml.neg2loglik_path(k_unit, s2_grid, _LAMBDA_MULTIPLIERS)
                for mult, val in zip(_LAMBDA_MULTIPLIERS, values):
                    z0 = [z + np.r_[np.log(mult), np.zeros(n_hyp - 1)] for z in z_unit]
                    if joint:
                        z0.append(np.log([s2_grid]))
                    z0 = np.concatenate(z0)
                    grid.append((val if np.isfinite(val) else robust(z0), z0, len(grid) // len(_LAMBDA_MULTIPLIERS)))
            grid.sort(key=lambda t: t[0])
            z_best, f_best = grid[0][1], grid[0][0]
            scale = max(abs(f_best), 1.0)  # a unit-sized objective keeps the first quasi-Newton step short
            # the best point of each of the best start rows (beta, rho): neighbours in lambda on one
            # row lie on one ridge, the rows' own best points may lie on different ones
            chosen, rows = [], set()
            for val, z0, row in grid:
                if row not in rows:
                    rows.add(row)
                    chosen.append(z0)
                if len(chosen) == _N_REFINED:
                    break
            for z0 in chosen:
                res = refine(value_grad, z0, bounds, scale)
                if res.fun * scale < f_best:
                    z_best, f_best = res.x, res.fun * scale
        params, s2 = unpack(z_best)
        if fixed is None:
            at_box = any(min(z - lo, hi - z) < 1e-3 for z, (lo, hi) in zip(z_best, bounds))
            betas = [p["beta"] for p in params]
            if at_box or any(not 2e-6 < b < 1 - 1e-6 for b in betas):
                self.warnings_.append(
                    f"a kernel hyperparameter ended on the bound of its search range (beta = "
                    f"{', '.join(f'{b:.3g}' for b in betas)}): the marginal likelihood is maximised at the edge, "
                    "which happens for a very short impulse response or unsuitable orders; check the data and the orders")
        lf = factor(params)
        theta, cov = ml.posterior(lf, s2)
        lml = -0.5 * ml.neg2loglik(lf, s2)
        if len(blocks) == 1:
            hyper = dict(params[0])
        else:
            hyper = {f"{name}_{key}": val for name, p in zip(self._block_names(), params) for key, val in p.items()}
        self.jitter_ = 0.0
        # the hat matrix Phi (Phi' Phi + s2 K^-1)^-1 Phi' is Phi cov Phi' / s2: its trace
        p_eff = float(np.sum((phi.T @ phi) * cov) / s2)
        return self._finish(orders, theta, cov, s2, u, y, hyper=hyper, lml=lml, effective_parameters=p_eff)

    def _block_names(self):
        return ["b"]


class FIR(_LinearRegressionEstimator):
    """Finite impulse response model ``y(t) = sum_k g_k u(t-nk-k) + e(t)``, Eq. (3.36).

    Parameters
    ----------
    n : int
        Number of impulse-response taps.
    nk : int, default 1
        Input delay (the first tap multiplies ``u(t-nk)``).
    kernel : {'tc', 'dc', 'di', 'ss', 'none'} or Kernel or None, default 'tc'
        Prior of the kernel-based PEM estimate; ``None``/``'none'`` gives least squares.
    noise_variance : 'ls', 'ml' or float, default 'ls'
        ``'ls'``: residual variance of the least-squares fit of the same order;
        ``'ml'``: estimated jointly with the hyperparameters; a float: known value.
    hyperparameters : dict or None
        Fixed kernel hyperparameters (skip the marginal-likelihood search).

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> u = rng.standard_normal(400)
    >>> y = np.convolve(u, [0, 1.0, 0.5, 0.25])[:400] + 0.01 * rng.standard_normal(400)
    >>> m = FIR(n=10, kernel="tc").fit(u, y)
    >>> np.round(m.impulse_response(4), 2).tolist()
    [0.0, 1.0, 0.5, 0.25]
    """

    model_name = "fir"

    def __init__(self, n=50, nk=1, kernel="tc", noise_variance="ls", hyperparameters=None):
        self.n = n
        self.nk = nk
        self.kernel = kernel
        self.noise_variance = noise_variance
        self.hyperparameters = hyperparameters

    def _orders(self):
        return Orders(nb=check_order(self.n, "n", minimum=1), nk=check_order(self.nk, "nk"))

    def _blocks(self, orders):
        return [orders.nb]


class ARX(_LinearRegressionEstimator):
    """ARX model ``A(q) y(t) = B(q) u(t-nk) + e(t)``, Eq. (3.34).

    With a kernel, the ``A`` and ``B`` blocks get separate priors (own
    ``lambda, beta``).

    Parameters
    ----------
    na, nb : int
        Orders of ``A`` (number of ``a_i``) and ``B`` (number of ``b_j``).
    nk : int, default 1
        Input delay.
    kernel, noise_variance, hyperparameters
        As for :class:`FIR`; ``hyperparameters`` may be a list ``[hyp_A, hyp_B]``.
        ``kernel=None`` (default) is least squares.
    """

    model_name = "arx"

    def __init__(self, na=2, nb=2, nk=1, kernel=None, noise_variance="ls", hyperparameters=None):
        self.na = na
        self.nb = nb
        self.nk = nk
        self.kernel = kernel
        self.noise_variance = noise_variance
        self.hyperparameters = hyperparameters

    def _orders(self):
        return Orders(
            na=check_order(self.na, "na"), nb=check_order(self.nb, "nb"), nk=check_order(self.nk, "nk")
        )

    def _blocks(self, orders):
        return [b for b in (orders.na, orders.nb) if b > 0]

    def _block_names(self):
        return [n for n, b in (("a", self.na), ("b", self.nb)) if b > 0]
