import numpy as np
import pytest
from scipy import stats

from mixtune.closed_loop import simulate
from mixtune.moments import (
    FIRPosterior,
    chi2_from_moments,
    distances,
    monte_carlo_returns,
    propagate_first_order,
    propagate_second_order,
)
from mixtune.policies import PI, Proportional, ThesisIntegrator
from mixtune.sysid import FIR

SIGMA2 = 0.1


@pytest.fixture
def posterior(rng):
    g = 0.3 * 0.8 ** np.arange(20)
    return FIRPosterior(g, 1e-3 * np.diag(0.9 ** np.arange(20)), SIGMA2)


def test_theta_zero_is_a_scaled_noncentral_chi_square(posterior):
    # u = 0, so J = sum (e_t - 1)^2 = sigma2 * chi2_10(10 / sigma2): mean 11, variance 4.2
    exact = stats.ncx2(df=10, nc=10 / SIGMA2, scale=SIGMA2)
    assert exact.mean() == pytest.approx(11.0) and exact.var() == pytest.approx(4.2)
    mc = monte_carlo_returns(posterior, Proportional(), 0.0, T=10, size=40000, random_state=0)
    assert abs(mc.mean() - 11.0) < 4 * np.sqrt(4.2 / 40000)
    assert abs(mc.var() - 4.2) < 0.15
    assert stats.kstest(mc, exact.cdf).pvalue > 1e-3
    second = propagate_second_order(posterior, Proportional(), 0.0, T=10)
    assert second.j_mean == pytest.approx(11.0) and second.j_var == pytest.approx(4.2)
    fit = chi2_from_moments(second.j_mean, second.j_var, 10)
    x = np.linspace(6, 18, 25)
    np.testing.assert_allclose(fit.cdf(x), exact.cdf(x), atol=1e-9)
    # the literal first-order propagation misses sigma2 in E[c_t] (it has mean 10, variance 4)
    first = propagate_first_order(posterior, Proportional(), 0.0, T=10)
    assert first.j_mean == pytest.approx(10.0) and first.j_var == pytest.approx(4.0)


@pytest.mark.parametrize("policy, theta", [(Proportional(), 0.4), (ThesisIntegrator(), 0.2), (PI(), [0.2, 0.1])])
def test_zero_covariance_propagation_equals_plain_simulation(posterior, policy, theta):
    post = FIRPosterior(posterior.mean, np.zeros((20, 20)), SIGMA2)
    sim = simulate(np.r_[0.0, post.mean], [1.0], policy, [theta] if np.ndim(theta) == 0 else [theta], 10).y[0]
    for prop in (propagate_first_order, propagate_second_order):
        np.testing.assert_allclose(prop(post, policy, theta, T=10).y_mean, sim, atol=1e-9)


def test_second_order_is_exact_when_only_noise_is_random(posterior):
    # with a known model the loop is linear in the noise: y is Gaussian and the quadratic-form moments are exact
    post = FIRPosterior(posterior.mean, np.zeros((20, 20)), SIGMA2)
    mom = propagate_second_order(post, Proportional(), 0.5, T=10)
    mc = monte_carlo_returns(post, Proportional(), 0.5, T=10, size=40000, random_state=1)
    assert abs(mc.mean() - mom.j_mean) < 4 * mc.std() / np.sqrt(40000)
    assert abs(mc.var() / mom.j_var - 1) < 0.05


def test_first_order_by_hand_for_two_steps():
    h, s, th = 0.7, 0.02, 0.5
    post = FIRPosterior(np.array([h]), np.array([[s]]), SIGMA2)
    m = propagate_first_order(post, Proportional(), th, T=2)
    sy1 = th**2 * s + th**2 * SIGMA2 * (s + h**2) + SIGMA2
    np.testing.assert_allclose(m.y_mean, [0.0, h * th])
    np.testing.assert_allclose(m.y_var, [SIGMA2, sy1])
    np.testing.assert_allclose(m.u_var[0], th**2 * SIGMA2)
    assert m.j_mean == pytest.approx(1 + (h * th - 1) ** 2)
    assert m.j_var == pytest.approx(4 * SIGMA2 + 4 * (h * th - 1) ** 2 * sy1)


@pytest.mark.parametrize("mean, var", [(11.0, 4.2), (30.0, 40.0), (5.0, 20.0)])  # the last one needs the fallback
def test_chi2_fit_matches_the_moments(mean, var):
    d = chi2_from_moments(mean, var, 10)
    assert d.mean() == pytest.approx(mean) and d.var() == pytest.approx(var)
    with pytest.raises(ValueError, match="positive"):
        chi2_from_moments(-1.0, 1.0, 10)


def test_distances(rng):
    x = rng.normal(size=20000)
    ks, w1 = distances(x, stats.norm())
    assert ks < 0.02 and w1 < 0.03
    ks, w1 = distances(x, stats.norm(loc=1.0))
    assert ks > 0.3 and abs(w1 - 1.0) < 0.05


def test_posterior_from_estimator(prototype_data):
    u, y = prototype_data
    post = FIRPosterior.from_estimator(FIR(n=15, kernel="tc").fit(u, y), noise_variance=0.01)
    assert post.n == 15 and post.noise_variance == 0.01
    with pytest.raises(ValueError, match="nk = 1"):
        FIRPosterior.from_estimator(FIR(n=15, nk=2, kernel="tc").fit(u, y))
