import numpy as np
import pytest
import torch

from mixtune.baselines.pilco import (
    PilcoPendulumConfig,
    RBFPolicy,
    fit_dynamics,
    gp_moment_match,
    narx_expected_costs,
    narx_rows,
    pilco_pendulum,
    saturating_cost,
    sin_moments,
    trig_moments,
)

DT = torch.float64


@pytest.fixture(scope="module")
def gp():
    rng = np.random.default_rng(0)
    X = rng.uniform(-2, 2, (120, 3))
    Y = np.column_stack([np.sin(X[:, 0]) * X[:, 1], np.cos(X[:, 2]) + 0.5 * X[:, 0]]) + 0.05 * rng.standard_normal((120, 2))
    return fit_dynamics(X, Y)


def _mc_moments(gp, m, s, n=300_000, seed=1):
    rng = np.random.default_rng(seed)
    xs = m + rng.standard_normal((n, m.size)) @ np.linalg.cholesky(s).T
    mu, var = (t.numpy() for t in gp.predict(torch.tensor(xs)))
    M = mu.mean(0)
    S = np.cov(mu.T) + np.diag(var.mean(0))
    C = (xs - xs.mean(0)).T @ (mu - M) / n
    return M, S, C


def test_moment_matching_equals_monte_carlo_through_the_same_gp(gp):
    rng = np.random.default_rng(2)
    m = np.array([0.3, -0.5, 0.8])
    A = 0.4 * rng.standard_normal((3, 3))
    s = A @ A.T + 0.05 * np.eye(3)
    M, S, V = gp_moment_match(gp, torch.tensor(m), torch.tensor(s))
    Mmc, Smc, Cmc = _mc_moments(gp, m, s)
    C = s @ V.numpy()
    assert np.linalg.norm(M.numpy() - Mmc) / np.linalg.norm(Mmc) < 1e-2
    assert np.linalg.norm(S.numpy() - Smc) / np.linalg.norm(Smc) < 1e-2
    assert np.linalg.norm(C - Cmc) / np.linalg.norm(Cmc) < 2e-2


def test_moment_matching_at_a_point_input_is_the_gp_prediction(gp):
    x = torch.tensor([0.2, 0.1, -0.4], dtype=DT)
    M, S, _ = gp_moment_match(gp, x, torch.zeros(3, 3, dtype=DT))
    mu, var = gp.predict(x[None])
    np.testing.assert_allclose(M.numpy(), mu[0].numpy(), rtol=1e-10)
    # the latent variance is a small difference of large terms (signal variances ~1e3): absolute tolerance
    np.testing.assert_allclose(np.diag(S.numpy()), var[0].numpy(), atol=1e-6)


def test_trig_and_sin_moments_against_monte_carlo():
    rng = np.random.default_rng(3)
    m = torch.tensor([0.5, 1.2], dtype=DT)
    s = torch.tensor([[0.3, 0.1], [0.1, 0.5]], dtype=DT)
    xs = rng.multivariate_normal(m.numpy(), s.numpy(), 400_000)
    mt, st = trig_moments(m, s, 1)
    aug = np.column_stack([xs, np.sin(xs[:, 1]), np.cos(xs[:, 1])])
    np.testing.assert_allclose(mt.numpy(), aug.mean(0), atol=5e-3)
    np.testing.assert_allclose(st.numpy(), np.cov(aug.T), atol=5e-3)
    ms, ss = sin_moments(m, s, [0, 1], scale=2.0)
    aug = np.column_stack([xs, 2 * np.sin(xs)])
    np.testing.assert_allclose(ms.numpy(), aug.mean(0), atol=1e-2)
    np.testing.assert_allclose(ss.numpy(), np.cov(aug.T), atol=1e-2)


def test_saturating_cost_against_monte_carlo():
    rng = np.random.default_rng(4)
    m = torch.tensor([0.2, 0.4], dtype=DT)
    s = torch.tensor([[0.2, 0.05], [0.05, 0.1]], dtype=DT)
    xs = rng.multivariate_normal(m.numpy(), s.numpy(), 400_000)
    target = np.array([0.0, 1.0])
    mc = np.mean(1 - np.exp(-np.sum((xs - target) ** 2, 1) / (2 * 0.5**2)))
    assert float(saturating_cost(m, s, torch.tensor(target), 0.5)) == pytest.approx(mc, abs=2e-3)


def test_rbf_policy_moments_against_monte_carlo():
    rng = np.random.default_rng(5)
    pol = RBFPolicy(rng.standard_normal((8, 2)), u_max=2.5, random_state=0)
    with torch.no_grad():
        pol.weights.mul_(10)
        m = torch.tensor([0.1, -0.2], dtype=DT)
        s = torch.tensor([[0.3, 0.05], [0.05, 0.2]], dtype=DT)
        mu, var, V = pol.moments(m, s)
        xs = torch.tensor(rng.multivariate_normal(m.numpy(), s.numpy(), 200_000))
        u = pol(xs).numpy()
    assert float(mu) == pytest.approx(u.mean(), abs=0.02)
    # the Gaussian approximation of the pre-squash RBF output makes Var approximate, not exact
    assert float(var) == pytest.approx(u.var(), rel=0.15)
    cov = (s.numpy() @ V.numpy()).ravel()
    cmc = ((xs.numpy() - xs.numpy().mean(0)) * (u - u.mean())[:, None]).mean(0)
    np.testing.assert_allclose(cov, cmc, atol=0.05)


def test_narx_rows_from_rest():
    u = np.array([1.0, 2.0, 3.0, 4.0])
    y = np.array([0.0, 0.5, 1.0, 1.5])
    X, Y = narx_rows(u, y, ny=2, nu=2)
    np.testing.assert_array_equal(X[0], [0.0, 0.0, 0.0, 0.0, 1.0])
    np.testing.assert_array_equal(X[2], [1.0, 0.5, 2.0, 1.0, 3.0])
    np.testing.assert_array_equal(Y, [0.5, 1.0, 1.5])


def test_narx_expected_costs_start_from_rest(gp):
    # a GP trained on y_{t+1} = 0: the prediction stays at the noise level, the cost is (0 - 1)^2 + noise
    rng = np.random.default_rng(0)
    X = rng.standard_normal((40, 9))
    zero = fit_dynamics(X, 1e-3 * rng.standard_normal(40))
    c = narx_expected_costs(zero, torch.tensor(0.0, dtype=DT), 5, 4, 4).detach().numpy()
    assert np.all(np.abs(c - 1.0) < 0.05)


def test_pilco_pendulum_smoke():
    cfg = PilcoPendulumConfig(horizon=8, n_trials=1, n_basis=4, lbfgs_iter=3, max_points=20)
    r = pilco_pendulum(cfg, seed=0)
    assert len(r["trial_cost"]) == 2 and len(r["success"]) == 1 and np.isfinite(r["predicted_cost"][0])


def test_pilco_narx_is_reproducible_and_charges_the_budget():
    from mixtune.baselines.pilco import PilcoNarxConfig, pilco_narx
    from mixtune.plants import BudgetedPlant, make_plant
    from mixtune.problem import TuningProblem

    cfg = PilcoNarxConfig(lbfgs_iter=3, n_scan=3, max_points=60)
    out = []
    for _ in range(2):
        oracle = BudgetedPlant(make_plant("prototype", random_state=0), 100)
        res = pilco_narx(oracle, TuningProblem(), cfg, random_state=0)
        theta, hist = res.theta_star[0], res.history
        out.append(theta)
        assert oracle.remaining == 0 and [r.kind for r in oracle.records] == ["identification", "query"]
        assert 0 <= theta <= 0.5 and len(hist) == 2
    assert out[0] == out[1]
