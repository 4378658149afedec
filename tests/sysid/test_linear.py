import numpy as np
import pytest
from scipy.signal import lfilter
from scipy.stats import multivariate_normal

from mixtune.sysid import ARX, FIR, TC, MarginalLikelihood, regressors
from mixtune.sysid.linear import kernel_factor


def test_regressors_closed_form():
    u = np.array([1.0, 2.0, 3.0, 4.0])
    y = np.array([10.0, 20.0, 30.0, 40.0])
    phi = regressors(u, y, na=1, nb=2, nk=1)
    expected = np.array([[0, 0, 0], [-10, 1, 0], [-20, 2, 1], [-30, 3, 2]], dtype=float)
    np.testing.assert_array_equal(phi, expected)


def test_ls_arx_equals_normal_equations(prototype_data):
    u, y = prototype_data
    m = ARX(na=4, nb=2, nk=3, kernel=None).fit(u, y)
    phi = regressors(u, y, 4, 2, 3)
    theta = np.linalg.solve(phi.T @ phi, phi.T @ y)
    np.testing.assert_allclose(m.parameters_, theta, rtol=1e-9, atol=1e-12)
    sigma2 = np.sum((y - phi @ theta) ** 2) / (y.size - 6)
    np.testing.assert_allclose(m.noise_variance_, sigma2, rtol=1e-10)
    np.testing.assert_allclose(m.covariance_, sigma2 * np.linalg.inv(phi.T @ phi), rtol=1e-8)
    # one-step prediction of an ARX model is the regression itself
    np.testing.assert_allclose(m.predict(u, y), phi @ theta, atol=1e-10)


def test_ls_arx_recovers_noise_free_system(rng):
    u = rng.standard_normal(300)
    a, b = [1, -1.5, 0.7], [0, 1.0, 0.5]
    y = lfilter(b, a, u)
    m = ARX(na=2, nb=2, nk=1).fit(u, y)
    np.testing.assert_allclose(m.a_, a, atol=1e-10)
    np.testing.assert_allclose(m.b_, b, atol=1e-10)


def _naive_neg2loglik(phi, y, k, sigma2):
    cov = phi @ k @ phi.T + sigma2 * np.eye(y.size)
    return -2 * multivariate_normal(mean=np.zeros(y.size), cov=cov).logpdf(y)


@pytest.mark.parametrize("n_samples", [40, 4])  # also N < n (more taps than data)
def test_marginal_likelihood_matches_dense_gaussian(rng, n_samples):
    n = 6
    phi = rng.standard_normal((n_samples, n))
    y = rng.standard_normal(n_samples)
    k = TC().matrix(n, {"lambda": 0.7, "beta": 0.6})
    ml = MarginalLikelihood(phi, y)
    np.testing.assert_allclose(
        ml.neg2loglik(kernel_factor(k), 0.3), _naive_neg2loglik(phi, y, k, 0.3), rtol=1e-10
    )


def test_posterior_matches_gaussian_conditioning(rng):
    n, nn, sigma2 = 8, 30, 0.2
    phi = rng.standard_normal((nn, n))
    y = rng.standard_normal(nn)
    k = TC().matrix(n, {"lambda": 1.3, "beta": 0.8})
    mean, cov = MarginalLikelihood(phi, y).posterior(kernel_factor(k), sigma2)
    s = phi @ k @ phi.T + sigma2 * np.eye(nn)
    gain = k @ phi.T @ np.linalg.inv(s)
    np.testing.assert_allclose(mean, gain @ y, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(cov, k - gain @ phi @ k, rtol=1e-8, atol=1e-12)


def test_kernel_ml_optimum_matches_brute_force_grid(rng):
    g = 0.8 ** np.arange(1, 11)
    u = rng.standard_normal(60)
    y = np.convolve(u, np.r_[0, g])[:60] + 0.3 * rng.standard_normal(60)
    m = FIR(n=10, kernel="tc", noise_variance=0.09).fit(u, y)
    phi = regressors(u, y, 0, 10, 1)
    lams = np.exp(np.linspace(np.log(1e-2), np.log(1e2), 81))
    betas = np.linspace(0.3, 0.99, 70)
    grid = np.array([[_naive_neg2loglik(phi, y, TC().matrix(10, {"lambda": la, "beta": be}), 0.09) for be in betas] for la in lams])
    i, j = np.unravel_index(np.argmin(grid), grid.shape)
    # the optimiser is at least as good as the best grid point and close to it
    assert -2 * m.log_marginal_likelihood_ <= grid[i, j] + 1e-6
    assert abs(np.log(m.hyperparameters_["lambda"]) - np.log(lams[i])) < 0.2
    assert abs(m.hyperparameters_["beta"] - betas[j]) < 0.02


@pytest.mark.parametrize("kernel", ["tc", "dc", "di", "ss"])
def test_kernels_beat_least_squares_on_high_order_fir(rng, kernel):
    poles = 0.9 * np.exp(1j * np.array([0.3, 1.2]))
    den = np.real(np.poly(np.r_[poles, poles.conj()]))
    g = lfilter([0, 1.0], den, np.eye(1, 60)[0])
    u = rng.standard_normal(150)
    y = lfilter([0, 1.0], den, u)
    y = y + np.sqrt(np.var(y) / 10) * rng.standard_normal(150)
    fit = lambda gh: 100 * (1 - np.linalg.norm(g - gh) / np.linalg.norm(g - g.mean()))
    reg = FIR(n=60, kernel=kernel).fit(u, y)
    ls = FIR(n=60, kernel=None).fit(u, y)
    assert fit(reg.impulse_response(60)) > fit(ls.impulse_response(60)) + 10


def test_ill_conditioned_input_and_beta_near_one(rng):
    u = lfilter([1.0], [1, -0.99], rng.standard_normal(300))  # strongly low-pass input
    y = lfilter([0, 0.5], [1, -0.9], u) + 0.1 * rng.standard_normal(300)
    for kernel in ("tc", "dc", "di", "ss"):
        m = FIR(n=80, kernel=kernel).fit(u, y)
        assert np.all(np.isfinite(m.parameters_)) and np.all(np.isfinite(m.covariance_))
        assert m.jitter_ == 0.0
    fixed = FIR(n=40, kernel="tc", hyperparameters={"lambda": 1.0, "beta": 1 - 1e-12}).fit(u, y)
    assert np.all(np.isfinite(fixed.covariance_))
    np.testing.assert_allclose(fixed.covariance_, fixed.covariance_.T, atol=1e-10)


def test_joint_noise_variance_estimate(rng):
    u = rng.standard_normal(2000)
    y = lfilter([0, 1.0], [1, -0.7], u) + 0.5 * rng.standard_normal(2000)
    m = FIR(n=30, kernel="tc", noise_variance="ml").fit(u, y)
    assert abs(m.noise_variance_ - 0.25) < 0.03


def test_arx_kernel_has_separate_block_hyperparameters(prototype_data):
    u, y = prototype_data
    m = ARX(na=10, nb=10, kernel="tc").fit(u, y)
    assert set(m.hyperparameters_) == {"a_lambda", "a_beta", "b_lambda", "b_beta"}
    assert m.log_marginal_likelihood_ is not None
    # judge by prediction: the identified impulse response is close to the truth
    g = lfilter([0, 0, 0, 0.28261, 0.50666], [1, -1.41833, 1.58939, -1.31608, 0.88642], np.eye(1, 40)[0])
    assert np.linalg.norm(m.impulse_response(40) - g) / np.linalg.norm(g) < 0.3


@pytest.mark.parametrize("kernel,params", [
    ("tc", {"lambda": 0.7, "beta": 0.6}),
    ("di", {"lambda": 0.7, "beta": 0.85}),
    ("ss", {"lambda": 2.0, "beta": 0.7}),
    ("dc", {"lambda": 0.7, "beta": 0.6, "rho": 0.4}),
    ("dc", {"lambda": 0.7, "beta": 0.6, "rho": 0.0}),
])
@pytest.mark.parametrize("n_samples", [40, 4])
def test_likelihood_gradient_matches_central_differences(rng, kernel, params, n_samples):
    from mixtune.sysid import get_kernel

    n, sigma2 = 7, 0.3
    phi = rng.standard_normal((n_samples, n))
    y = rng.standard_normal(n_samples)
    ml, ker = MarginalLikelihood(phi, y), get_kernel(kernel)
    k, grads = ker.matrix_and_grads(n, params)
    np.testing.assert_allclose(k, ker.matrix(n, params), rtol=1e-12)
    value, dk, ds = ml.neg2loglik_grad(k, sigma2, noise_grad=True)
    np.testing.assert_allclose(value, _naive_neg2loglik(phi, y, k, sigma2), rtol=1e-10)

    def f(z, s2=sigma2):
        return _naive_neg2loglik(phi, y, ker.matrix(n, ker.from_unconstrained(z)), s2)

    z, h = ker.to_unconstrained(params), 1e-5
    for i, g in enumerate(grads):
        e = np.eye(len(z))[i] * h
        np.testing.assert_allclose(np.sum(dk * g), (f(z + e) - f(z - e)) / (2 * h), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(ds, (f(z, sigma2 + h) - f(z, sigma2 - h)) / (2 * h), rtol=1e-5)


def test_likelihood_path_equals_pointwise(rng):
    phi, y = rng.standard_normal((50, 8)), rng.standard_normal(50)
    ml, k = MarginalLikelihood(phi, y), TC().matrix(8, {"lambda": 1.0, "beta": 0.7})
    mults = [1e-3, 0.5, 1.0, 40.0]
    expected = [ml.neg2loglik(kernel_factor(c * k), 0.2) for c in mults]
    np.testing.assert_allclose(ml.neg2loglik_path(k, 0.2, mults), expected, rtol=1e-10)


def test_gram_shortcut_agrees_with_qr_and_falls_back_when_ill_conditioned(rng):
    from scipy.linalg import qr

    phi, y = rng.standard_normal((500, 10)), rng.standard_normal(500)
    ml = MarginalLikelihood(phi, y)
    r = qr(np.column_stack([phi, y]), mode="r")[0][:11]
    sign = np.sign(np.diag(r))
    np.testing.assert_allclose(ml.r1, (sign[:10, None] * r[:10, :10]), rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(abs(ml.r3), abs(r[10, 10]), rtol=1e-8)
    assert MarginalLikelihood._gram_factor(np.column_stack([phi, y])) is not None
    # nearly collinear columns (condition 1e7): the Gram matrix would square it, so QR is used
    bad = phi.copy()
    bad[:, 1] = bad[:, 0] + 1e-7 * bad[:, 1]
    assert MarginalLikelihood._gram_factor(np.column_stack([bad, y])) is None
    k = TC().matrix(10, {"lambda": 1.0, "beta": 0.8})
    np.testing.assert_allclose(
        MarginalLikelihood(bad, y).neg2loglik(kernel_factor(k), 0.5), _naive_neg2loglik(bad, y, k, 0.5), rtol=1e-9)
    # an exact fit (residual ~ 0): the Gram form would cancel, QR is used
    assert MarginalLikelihood._gram_factor(np.column_stack([phi, phi @ np.ones(10)])) is None


def test_user_kernel_without_derivatives_fits_like_the_builtin(rng):
    from mixtune.sysid import Kernel

    class MyTC(Kernel):  # only matrix(): the search differences numerically
        name = "mytc"

        def matrix(self, n, params):
            k = np.arange(1, n + 1)
            return params["lambda"] * params["beta"] ** np.maximum.outer(k, k)

    u = rng.standard_normal(300)
    y = np.convolve(u, np.r_[0, 0.8 ** np.arange(1, 21)])[:300] + 0.2 * rng.standard_normal(300)
    ours, builtin = FIR(n=20, kernel=MyTC()).fit(u, y), FIR(n=20, kernel="tc").fit(u, y)
    np.testing.assert_allclose(ours.log_marginal_likelihood_, builtin.log_marginal_likelihood_, rtol=1e-6)


def test_effective_parameters_are_the_hat_matrix_trace_and_unbias_the_output_noise():
    # least squares: the trace of the hat matrix is the number of parameters, a TC fit's fewer
    rng = np.random.default_rng(0)
    num, den = [0.0, -0.5136, 1.2806, 0.0], [1.0, -0.8759, 0.68, -0.0371]
    u = rng.standard_normal(60)
    y = lfilter(num, den, u) + 0.1 * rng.standard_normal(60)
    assert ARX(na=2, nb=2).fit(u, y).effective_parameters_ == 4.0
    tc = ARX(na=10, nb=10, kernel="tc").fit(u, y)
    phi = regressors(u, y, 10, 10, 1)
    lam = tc.noise_variance_ * np.linalg.inv(tc.covariance_) - phi.T @ phi  # sigma2 K^-1
    hat = phi @ np.linalg.solve(phi.T @ phi + lam, phi.T)
    assert tc.effective_parameters_ == pytest.approx(np.trace(hat), rel=1e-6)
    assert 1.0 < tc.effective_parameters_ < 20.0
    # a short record's in-sample simulation residual is short of the output noise (variance 0.01)
    # by the share of the samples the fit spends; over n - p_eff it is not
    raw, unbiased = [], []
    for seed in range(120):
        r = np.random.default_rng(seed)
        u = r.standard_normal(50)
        fit = ARX(na=10, nb=10, kernel="tc").fit(u, lfilter(num, den, u) + 0.1 * r.standard_normal(50))
        raw.append(fit.output_noise_variance_ / 0.01)
        unbiased.append(fit.unbiased_output_noise_variance_ / 0.01)
    se = np.std(unbiased) / np.sqrt(len(unbiased))
    assert np.mean(raw) < 0.88
    assert abs(np.mean(unbiased) - 1.0) < 3 * se
