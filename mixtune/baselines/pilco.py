"""PILCO (Algorithm 1; Deisenroth & Rasmussen 2011).

* Dynamics: one GP per target dimension with a squared-exponential ARD kernel,
  trained by marginal likelihood (GPyTorch/BoTorch), on all data.
* Long-term prediction: exact moment matching of a Gaussian input through the
  GP (:func:`gp_moment_match`), through the policy (linear, or an RBF network
  with sine saturation) and through trigonometric augmentation of angles.
* Policy search: the expected cost over the horizon is a differentiable
  function of the policy parameters (autograd); L-BFGS.

Everything here works in float64 torch tensors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from .base import TuneResult
from ..errors import MixtuneError

__all__ = [
    "SEGPModel",
    "gp_moment_match",
    "fit_dynamics",
    "trig_moments",
    "sin_moments",
    "saturating_cost",
    "RBFPolicy",
    "PilcoPendulumConfig",
    "pilco_pendulum",
    "PilcoNarxConfig",
    "pilco_narx",
    "narx_rows",
    "narx_expected_costs",
]

DT = torch.float64


@dataclass
class SEGPModel:
    """Hyperparameters and training data of ``E`` independent SE-ARD GPs on a common input set.

    Attributes
    ----------
    X : ``N x D`` training inputs
    beta : ``N x E``, ``(K_a + s2_a I)^{-1} y_a``
    iK : ``E x N x N`` or None, ``(K_a + s2_a I)^{-1}`` (None: an RBF network, no latent variance)
    lengthscales : ``E x D``
    signal_var : ``E``
    noise_var : ``E``
    """

    X: torch.Tensor
    beta: torch.Tensor
    iK: torch.Tensor | None
    lengthscales: torch.Tensor
    signal_var: torch.Tensor
    noise_var: torch.Tensor

    def kernel(self, a: int, x1, x2):
        d = (x1[:, None, :] - x2[None, :, :]) / self.lengthscales[a]
        return self.signal_var[a] * torch.exp(-0.5 * (d**2).sum(-1))

    def predict(self, x):
        """Posterior mean ``n x E`` and latent variance ``n x E`` at deterministic inputs ``x`` (``n x D``)."""
        means, variances = [], []
        for a in range(self.beta.shape[1]):
            k = self.kernel(a, x, self.X)
            means.append(k @ self.beta[:, a])
            if self.iK is None:
                variances.append(torch.zeros(x.shape[0], dtype=x.dtype))
            else:
                variances.append(self.signal_var[a] - torch.einsum("ni,ij,nj->n", k, self.iK[a], k))
        return torch.stack(means, -1), torch.stack(variances, -1)


def gp_moment_match(gp: SEGPModel, m: torch.Tensor, s: torch.Tensor):
    """Moments of ``f(x)``, ``x ~ N(m, s)``, for the GP ``gp``: exact for the SE kernel.

    Returns ``(M, S, V)``: mean ``E``, covariance ``E x E`` (latent, without the
    observation noise) and ``V = s^{-1} Cov[x, f]`` (``D x E``).
    """
    X, beta = gp.X, gp.beta
    n, d = X.shape
    e = beta.shape[1]
    inp = X - m  # N x D
    eye = torch.eye(d, dtype=DT)
    M, V, logk = [], [], []
    for a in range(e):
        il = 1.0 / gp.lengthscales[a]
        inn = inp * il  # nu / l
        B = il[:, None] * s * il[None, :] + eye
        t = torch.linalg.solve(B, inn.T).T  # N x D
        lvec = torch.exp(-0.5 * (inn * t).sum(-1))
        lb = lvec * beta[:, a]
        c = gp.signal_var[a] / torch.sqrt(torch.linalg.det(B))
        M.append(lb.sum() * c)
        V.append((t * il) .T @ lb * c)
        logk.append(torch.log(gp.signal_var[a]) - 0.5 * (inn**2).sum(-1))
    M = torch.stack(M)
    V = torch.stack(V, -1)
    S = torch.zeros(e, e, dtype=DT)
    for a in range(e):
        ii = inp / gp.lengthscales[a] ** 2
        for b in range(a + 1):
            R = s @ torch.diag(1.0 / gp.lengthscales[a] ** 2 + 1.0 / gp.lengthscales[b] ** 2) + eye
            tdet = 1.0 / torch.sqrt(torch.linalg.det(R))
            ij = inp / gp.lengthscales[b] ** 2
            Q = torch.linalg.solve(R, s) / 2.0  # R^{-1} s / 2
            # maha(ii, -ij, Q): (ii_p + ij_q)' Q (ii_p + ij_q)
            aQ = ii @ Q
            bQ = ij @ Q
            maha = (aQ * ii).sum(-1)[:, None] + (bQ * ij).sum(-1)[None, :] + 2.0 * aQ @ ij.T
            L = torch.exp(logk[a][:, None] + logk[b][None, :] + maha)
            val = tdet * (beta[:, a] @ L @ beta[:, b])
            if a == b:
                if gp.iK is not None:
                    val = val - tdet * (gp.iK[a] * L).sum() + gp.signal_var[a]
                S = S.index_put((torch.tensor(a), torch.tensor(a)), val)
            else:
                S = S.index_put((torch.tensor(a), torch.tensor(b)), val)
                S = S.index_put((torch.tensor(b), torch.tensor(a)), val)
    S = S - torch.outer(M, M)
    return M, S, V


def fit_dynamics(X: np.ndarray, Y: np.ndarray, max_points: int | None = None, random_state=None) -> SEGPModel:
    """Train one SE-ARD GP per column of ``Y`` by marginal likelihood (BoTorch ``SingleTaskGP``).

    ``random_state`` seeds the subsample (when ``max_points`` is exceeded) and the
    random restarts of the hyperparameter fit, so the fit is reproducible.
    """
    import warnings

    from botorch.exceptions.warnings import InputDataWarning
    from botorch.fit import fit_gpytorch_mll
    from botorch.models import SingleTaskGP
    from gpytorch.kernels import RBFKernel, ScaleKernel
    from gpytorch.means import ZeroMean
    from gpytorch.mlls import ExactMarginalLogLikelihood

    X = np.asarray(X, dtype=float)
    Y = np.asarray(Y, dtype=float).reshape(X.shape[0], -1)
    if max_points is not None and X.shape[0] > max_points:
        rng = np.random.default_rng(random_state)
        idx = np.sort(rng.choice(X.shape[0], max_points, replace=False))
        X, Y = X[idx], Y[idx]
    tx = torch.tensor(X, dtype=DT)
    torch_seed = int(np.random.default_rng(random_state).integers(2**31))
    betas, iks, ls, sv, nv = [], [], [], [], []
    for a in range(Y.shape[1]):
        ty = torch.tensor(Y[:, a : a + 1], dtype=DT)
        covar = ScaleKernel(RBFKernel(ard_num_dims=X.shape[1]))
        # BoTorch retries a failed fit from random prior draws: seed them from random_state
        with warnings.catch_warnings(), torch.random.fork_rng():
            warnings.simplefilter("ignore", InputDataWarning)
            torch.manual_seed(torch_seed + a)
            gp = SingleTaskGP(tx, ty, covar_module=covar, mean_module=ZeroMean(), outcome_transform=None)
            gp.likelihood.noise_covar.raw_noise.data.fill_(-5.0)
            fit_gpytorch_mll(ExactMarginalLogLikelihood(gp.likelihood, gp), optimizer_kwargs={"options": {"maxiter": 150}})
        l = gp.covar_module.base_kernel.lengthscale.detach().reshape(-1)
        a2 = gp.covar_module.outputscale.detach().reshape(())
        s2 = gp.likelihood.noise.detach().reshape(())
        K = a2 * torch.exp(-0.5 * (((tx[:, None, :] - tx[None, :, :]) / l) ** 2).sum(-1))
        Kn = K + s2 * torch.eye(tx.shape[0], dtype=DT)
        Lc = torch.linalg.cholesky(Kn)
        ik = torch.cholesky_inverse(Lc)
        betas.append(torch.cholesky_solve(ty, Lc).reshape(-1))
        iks.append(ik)
        ls.append(l)
        sv.append(a2)
        nv.append(s2)
    return SEGPModel(tx, torch.stack(betas, -1), torch.stack(iks), torch.stack(ls), torch.stack(sv), torch.stack(nv))


def sin_moments(m, s, idx, scale=1.0):
    """Append ``scale * sin(x_i)`` for ``i`` in ``idx`` (each approximated jointly Gaussian).

    Returns the augmented mean and covariance.
    """
    mi = m[idx]
    si = s[idx][:, idx]
    vi = torch.diagonal(si)
    em = scale * torch.exp(-vi / 2) * torch.sin(mi)
    # E[sin a sin b] = (exp(-(va+vb-2cab)/2) cos(ma-mb) - exp(-(va+vb+2cab)/2) cos(ma+mb)) / 2
    va, vb = vi[:, None], vi[None, :]
    sq = (torch.exp(-(va + vb - 2 * si) / 2) * torch.cos(mi[:, None] - mi[None, :])
          - torch.exp(-(va + vb + 2 * si) / 2) * torch.cos(mi[:, None] + mi[None, :])) / 2
    cov_new = scale**2 * sq - torch.outer(em, em)
    cross = s[:, idx] * (scale * torch.exp(-vi / 2) * torch.cos(mi))[None, :]  # Cov[x, sin x_i] = Cov[x, x_i] E[cos x_i]
    return _augment(m, s, em, cov_new, cross)


def trig_moments(m, s, i):
    """Append ``sin(x_i)`` and ``cos(x_i)`` (exact first and second moments)."""
    mi, vi = m[i], s[i, i]
    e1 = torch.exp(-vi / 2)
    e2 = torch.exp(-2 * vi)
    es, ec = e1 * torch.sin(mi), e1 * torch.cos(mi)
    vs = (1 - e2 * torch.cos(2 * mi)) / 2 - es**2
    vc = (1 + e2 * torch.cos(2 * mi)) / 2 - ec**2
    csc = e2 * torch.sin(2 * mi) / 2 - es * ec
    cov_new = torch.stack([torch.stack([vs, csc]), torch.stack([csc, vc])])
    cross = torch.stack([s[:, i] * ec, -s[:, i] * es], -1)
    return _augment(m, s, torch.stack([es, ec]), cov_new, cross)


def _augment(m, s, m_new, s_new, cross):
    mm = torch.cat([m, m_new])
    top = torch.cat([s, cross], 1)
    bottom = torch.cat([cross.T, s_new], 1)
    return mm, torch.cat([top, bottom], 0)


def saturating_cost(m, s, target, width):
    """``E[1 - exp(-|x - target|^2 / (2 width^2))]`` for ``x ~ N(m, s)`` (closed form)."""
    d = m.shape[0]
    W = torch.eye(d, dtype=DT) / width**2
    SW = s @ W
    iSW = torch.linalg.solve((torch.eye(d, dtype=DT) + SW).T, W.T).T  # W (I + S W)^{-1}
    diff = m - target
    return 1 - torch.exp(-0.5 * diff @ iSW @ diff) / torch.sqrt(torch.linalg.det(torch.eye(d, dtype=DT) + SW))


class RBFPolicy(torch.nn.Module):
    """``u = u_max sin(sum_i w_i exp(-|x - c_i|^2_Lambda / 2))``: PILCO's RBF controller with sine squashing."""

    def __init__(self, centers: np.ndarray, u_max: float, random_state=None):
        super().__init__()
        rng = np.random.default_rng(random_state)
        c = torch.tensor(centers, dtype=DT)
        self.centers = torch.nn.Parameter(c)
        self.weights = torch.nn.Parameter(torch.tensor(0.1 * rng.standard_normal(c.shape[0]), dtype=DT))
        self.log_ls = torch.nn.Parameter(torch.zeros(c.shape[1], dtype=DT))
        self.u_max = float(u_max)

    def as_gp(self) -> SEGPModel:
        ls = torch.exp(self.log_ls)
        return SEGPModel(self.centers, self.weights[:, None], None, ls[None, :], torch.ones(1, dtype=DT), torch.zeros(1, dtype=DT))

    def moments(self, m, s):
        """Mean ``1``, variance ``1 x 1`` and ``V = s^{-1} Cov[x, u]`` (``D x 1``) of the squashed
        action for ``x ~ N(m, s)``; ``V`` is carried analytically (no inversion of ``s``)."""
        M, S, V = gp_moment_match(self.as_gp(), m, s)
        # u = u_max sin(a), a ~ N(M, S): E[u], Var[u]; Cov[x, u] = Cov[x, a] u_max E[cos a]
        e1 = torch.exp(-S[0, 0] / 2)
        mu = self.u_max * e1 * torch.sin(M)
        var = self.u_max**2 * (1 - torch.exp(-2 * S[0, 0]) * torch.cos(2 * M)) / 2 - mu**2
        return mu, var.reshape(1, 1), V * (self.u_max * e1 * torch.cos(M))

    def forward(self, x):
        k = torch.exp(-0.5 * (((x[:, None, :] - self.centers[None]) / torch.exp(self.log_ls)) ** 2).sum(-1))
        return self.u_max * torch.sin(k @ self.weights)


def _optimize(params, objective, max_iter):
    """L-BFGS with a strong-Wolfe line search on ``objective()`` (autograd gradients).

    The best finite parameters seen are kept: a diverging step (NaN cost or a
    non-PD covariance on the way) never leaves the parameters worse than they started.
    """
    opt = torch.optim.LBFGS(params, max_iter=max_iter, line_search_fn="strong_wolfe", tolerance_grad=1e-7)
    with torch.no_grad():
        best = [float(objective()), [p.detach().clone() for p in params]]

    def closure():
        opt.zero_grad()
        val = objective()
        if not torch.isfinite(val):
            return torch.tensor(float("inf"), dtype=DT)
        val.backward()
        if float(val.detach()) < best[0]:
            best[0], best[1] = float(val.detach()), [p.detach().clone() for p in params]
        return val

    try:
        opt.step(closure)
    except (RuntimeError, torch.linalg.LinAlgError):
        pass
    with torch.no_grad():
        for p, b in zip(params, best[1]):
            p.copy_(b)
    return best[0]


# ---------------------------------------------------------------- pendulum swing-up
@dataclass
class PilcoPendulumConfig:
    """PILCO on the swing-up pendulum (Deisenroth & Rasmussen 2011, Sec. 5)."""

    horizon: int = 40  # 4 s at dt = 0.1
    n_trials: int = 10  # learned trials after the random one
    n_basis: int = 30
    u_max: float = 2.5
    cost_width: float = 0.5
    init_std: float = 0.1
    max_points: int = 300
    lbfgs_iter: int = 60
    success_angle: float = 0.3  # rad from upright over the last second
    stop_after: int = 2  # consecutive successful trials that end the learning
    #: Fresh random policies optimised beside the current one when the current one does not
    #: predict a swing-up (a predicted mean cost per step above ``restart_cost``); the policy
    #: with the lowest predicted cost is run. PILCO's own remedy for a local optimum.
    restarts: int = 2
    restart_cost: float = 0.6


def _pendulum_rollout_cost(gp: SEGPModel, policy: RBFPolicy, cfg: PilcoPendulumConfig):
    """Expected sum of saturating tip costs over the horizon (state ``[omega, phi]``)."""
    m = torch.zeros(2, dtype=DT)
    s = torch.eye(2, dtype=DT) * cfg.init_std**2
    total = torch.zeros((), dtype=DT)
    target = torch.tensor([0.0, 1.0], dtype=DT)
    for _ in range(cfg.horizon):
        ma, sa = trig_moments(m, s, 1)  # [omega, phi, sin, cos]
        pin = [0, 2, 3]
        mu_u, su, vu = policy.moments(ma[pin], sa[pin][:, pin])
        cov_au = sa[:, pin] @ vu  # Cov[aug, u]
        mj = torch.cat([ma, mu_u])
        sj = torch.cat([torch.cat([sa, cov_au], 1), torch.cat([cov_au.T, su], 1)], 0)
        gin = [0, 2, 3, 4]  # GP input [omega, sin, cos, u]
        md, sd, vd = gp_moment_match(gp, mj[gin], sj[gin][:, gin])
        c = sj[:2][:, gin] @ vd  # Cov[state, delta]
        m = m + md
        s = s + sd + c + c.T + torch.diag(gp.noise_var)
        s = 0.5 * (s + s.T)
        mt, st = trig_moments(m, s, 1)
        mp = torch.stack([mt[2], -mt[3]])  # tip (sin phi, -cos phi)
        sp = torch.stack([torch.stack([st[2, 2], -st[2, 3]]), torch.stack([-st[3, 2], st[3, 3]])])
        total = total + saturating_cost(mp, sp, target, cfg.cost_width)
    return total


def pilco_pendulum(cfg: PilcoPendulumConfig | None = None, seed: int = 0):
    """Algorithm 1 on the swing-up: 1 random trial, then up to ``n_trials`` learned ones.

    Returns a dict with the true cost of every trial, whether each learned trial
    swung up and stayed up (within ``success_angle`` of upright over the last
    second) and the trial of first success. Learning stops once ``stop_after``
    consecutive trials succeed.
    """
    from ..envs import SwingUpPendulum

    cfg = PilcoPendulumConfig() if cfg is None else cfg
    rng = np.random.default_rng(seed)
    torch.manual_seed(seed)
    env = SwingUpPendulum(horizon=cfg.horizon, u_max=cfg.u_max, init_std=cfg.init_std)
    obs, _ = env.reset(seed=seed)
    X, Y, costs, success = [], [], [], []

    def record(policy_fn):
        obs, _ = env.reset()
        tot, phis = 0.0, []
        for _ in range(cfg.horizon):
            u = float(policy_fn(obs))
            nxt, r, _, _, info = env.step([u])
            X.append([obs[0], np.sin(obs[1]), np.cos(obs[1]), u])
            Y.append(nxt - obs)
            tot += -r
            phis.append(info["state"][1])
            obs = nxt
        costs.append(tot)
        last = np.array(phis[-10:])
        return bool(np.all(np.abs(np.mod(last, 2 * np.pi) - np.pi) < cfg.success_angle))

    record(lambda o: rng.uniform(-cfg.u_max, cfg.u_max))

    def new_policy():
        # centres spread over the states a swing-up visits: every angle, moderate speeds
        ang = rng.uniform(-np.pi, np.pi, cfg.n_basis)
        centers = np.column_stack([rng.normal(0, 2.0, cfg.n_basis), np.sin(ang), np.cos(ang)])
        return RBFPolicy(centers, cfg.u_max, random_state=rng.integers(2**31))

    policy = new_policy()
    predicted, restarted = [], []
    for trial in range(cfg.n_trials):
        gp = fit_dynamics(np.array(X), np.array(Y), cfg.max_points, random_state=seed + trial)

        def optimise(pol):
            return _optimize(list(pol.parameters()), lambda: _pendulum_rollout_cost(gp, pol, cfg), cfg.lbfgs_iter)

        best = optimise(policy)
        n_restarted = 0
        while best > cfg.restart_cost * cfg.horizon and n_restarted < cfg.restarts:
            n_restarted += 1
            cand = new_policy()
            val = optimise(cand)
            if val < best:
                policy, best = cand, val
        predicted.append(best)
        restarted.append(n_restarted)

        def act(o):
            with torch.no_grad():
                x = torch.tensor([[o[0], np.sin(o[1]), np.cos(o[1])]], dtype=DT)
                return float(policy(x)[0])

        success.append(record(act))
        if len(success) >= cfg.stop_after and all(success[-cfg.stop_after :]):
            break  # Algorithm 1, line 13: the task is learned
    first = next((i + 1 for i, s in enumerate(success) if s), None)
    return {"seed": seed, "trial_cost": costs, "predicted_cost": predicted, "success": success, "first_success": first,
            "restarts": restarted}


# ---------------------------------------------------------------- input-output plants (NARX state)
@dataclass
class PilcoNarxConfig:
    """PILCO for a SISO input-output plant: the state is the last ``ny`` outputs and ``nu`` inputs."""

    ny: int = 4
    nu: int = 4
    n_init: int = 50  # samples of the random (white-noise) first experiment
    lbfgs_iter: int = 15
    max_points: int = 200
    n_scan: int = 6


def narx_rows(u, y, ny, nu):
    """GP inputs ``[y_t..y_{t-ny+1}, u_{t-1}..u_{t-nu}, u_t]`` and targets ``y_{t+1}`` from one record from rest."""
    n = len(u)
    pad_y = np.r_[np.zeros(ny), y]
    pad_u = np.r_[np.zeros(nu), u]
    rows, targets = [], []
    for t in range(n - 1):
        ys = pad_y[t + ny : t : -1][:ny]
        us = np.array([pad_u[t + nu - k] for k in range(1, nu + 1)])
        rows.append(np.r_[ys, us, u[t]])
        targets.append(y[t + 1])
    return np.array(rows), np.array(targets)


def narx_expected_costs(gp: SEGPModel, theta, L: int, ny: int, nu: int, reference: float = 1.0):
    """Expected ``E[(y_t - r)^2]`` for ``t < L`` under policy (5.38) ``u_t = theta (u_{t-1} + r - y_t)``."""
    d = ny + nu
    m = torch.zeros(d, dtype=DT)
    s = torch.zeros(d, d, dtype=DT)
    s = s.index_put((torch.tensor(0), torch.tensor(0)), gp.noise_var[0])  # y_0 = e_0
    # u_t = w' s_t + theta r with w = theta (e_{u_{t-1}} - e_{y_t}), the same at every step
    sel = torch.zeros(d, dtype=DT)
    sel[ny], sel[0] = 1.0, -1.0
    w = theta * sel
    out = []
    for t in range(L):
        out.append((m[0] - reference) ** 2 + s[0, 0])
        if t == L - 1:
            break
        mu_u = w @ m + theta * reference
        cov_su = s @ w
        mj = torch.cat([m, mu_u[None]])
        sj = torch.cat([torch.cat([s, cov_su[:, None]], 1), torch.cat([cov_su[None, :], (w @ s @ w)[None, None]], 1)], 0)
        my, sy, vy = gp_moment_match(gp, mj, sj)
        cov_jy = sj @ vy  # (d+1) x 1
        z_m = torch.cat([mj, my])
        z_s = torch.cat([torch.cat([sj, cov_jy], 1), torch.cat([cov_jy.T, sy + gp.noise_var[0]], 1)], 0)
        # new state [y_{t+1}, y_t .. y_{t-ny+2}, u_t, u_{t-1} .. u_{t-nu+1}]
        idx = [d + 1] + list(range(0, ny - 1)) + [d] + list(range(ny, ny + nu - 1))
        m = z_m[idx]
        s = z_s[idx][:, idx]
        s = 0.5 * (s + s.T)
    return torch.stack(out)


def pilco_narx(oracle, problem, config: PilcoNarxConfig | None = None, random_state=None) -> TuneResult:
    """Algorithm 1 on an input-output plant with the scalar policy (5.38); every rollout is a charged query.

    ``history``: ``(theta, predicted return, measured return or None)`` per policy optimisation.
    """
    from ..policies import ThesisIntegrator

    cfg = PilcoNarxConfig() if config is None else config
    if not isinstance(problem.policy, ThesisIntegrator) or np.ndim(problem.reference) != 0:
        raise MixtuneError("PILCO's NARX propagation is written for policy (5.38) with a step reference")
    spec, reference = problem.spec, float(problem.reference)
    rng = np.random.default_rng(random_state)
    lo, hi = map(float, problem.box[0])
    n_init = min(cfg.n_init, oracle.remaining)
    if n_init < 2:
        raise MixtuneError(f"PILCO needs at least 2 samples for its random first experiment; {oracle.remaining} remain")
    u0 = rng.standard_normal(n_init)
    y0 = oracle.identify(u0)
    X, Y = narx_rows(u0, y0, cfg.ny, cfg.nu)
    weights = torch.tensor(spec.weights(), dtype=DT)
    z = torch.zeros((), dtype=DT, requires_grad=True)  # theta = lo + (hi - lo) sigmoid(z)
    hist = []
    policy = ThesisIntegrator()
    while True:
        gp = fit_dynamics(X, Y, cfg.max_points, random_state=rng.integers(1 << 31))

        def objective():
            th = lo + (hi - lo) * torch.sigmoid(z)
            return weights @ narx_expected_costs(gp, th, spec.L, cfg.ny, cfg.nu, reference)

        # a coarse scan of Theta picks the start, L-BFGS refines it
        grid = np.linspace(0.05, 0.95, cfg.n_scan)
        scan = []
        for frac in grid:
            with torch.no_grad():
                z.fill_(math.log(frac / (1 - frac)))
                scan.append(float(objective()))
        with torch.no_grad():
            k = int(np.nanargmin(np.where(np.isfinite(scan), scan, np.nan)))
            z.fill_(math.log(grid[k] / (1 - grid[k])))
        best_val = _optimize([z], objective, cfg.lbfgs_iter)
        if not np.isfinite(best_val) or best_val > scan[k]:
            with torch.no_grad():
                z.fill_(math.log(grid[k] / (1 - grid[k])))
            best_val = scan[k]
        theta = float(lo + (hi - lo) / (1 + math.exp(-float(z.detach()))))
        if oracle.remaining < spec.L:
            hist.append((theta, best_val, None))
            return TuneResult(theta_star=np.array([theta]), history=hist)
        costs = oracle.query(policy, theta, spec, reference)
        rec = oracle.records[-1]
        Xq, Yq = narx_rows(rec.u, rec.y, cfg.ny, cfg.nu)
        X, Y = np.vstack([X, Xq]), np.r_[Y, Yq]
        hist.append((theta, best_val, float(spec.returns(costs))))
