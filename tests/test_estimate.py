import numpy as np
import pytest

from mixtune.closed_loop import simulate
from mixtune.costs import ReturnSpec
from mixtune.estimate import model_based_cost, model_free_estimate
from mixtune.plants import PROTOTYPE_A, PROTOTYPE_B, make_plant
from mixtune.policies import ThesisIntegrator
from mixtune.sysid import ARX, ModelSamples, Orders

SPEC = ReturnSpec(T=10, L=50)


def test_return_weights_equal_window_average(rng):
    c = rng.random(50)
    sums = [c[i : i + 10].sum() for i in range(41)]
    assert SPEC.returns(c) == pytest.approx(np.mean(sums))
    spec = ReturnSpec(T=3, L=6, discount=0.5)
    sums = [c[i] + 0.5 * c[i + 1] + 0.25 * c[i + 2] for i in range(4)]
    assert spec.returns(c[:6]) == pytest.approx(np.mean(sums))
    with pytest.raises(ValueError, match="at least one window"):
        ReturnSpec(T=10, L=5)


def test_engine_equals_per_model_simulation(prototype_data):
    u, y = prototype_data
    est = ARX(na=4, nb=4, kernel="tc").fit(u, y)
    samples = est.sample(40, random_state=0)
    theta = np.array([0.0, 0.05, 0.1, 0.3])
    mb = model_based_cost(samples, ThesisIntegrator(), theta, SPEC)
    p = samples.polynomials
    per_model = np.array(
        [[SPEC.returns((simulate(p["b"][i], p["a"][i], ThesisIntegrator(), [th], 50).y[0] - 1) ** 2) for th in theta] for i in range(40)]
    )
    np.testing.assert_allclose(mb.returns, per_model, rtol=1e-10)
    np.testing.assert_allclose(mb.mean, per_model.mean(0), rtol=1e-10)
    np.testing.assert_allclose(mb.var, per_model.var(0, ddof=1), rtol=1e-8)
    assert mb.var[0] == 0.0  # theta = 0: the input is zero, every model agrees (SPEC pitfall)


def test_engine_on_the_true_model_with_exact_noise_equals_the_expected_cost():
    orders = Orders(na=4, nb=2, nk=3)
    theta_true = np.r_[PROTOTYPE_A[1:], PROTOTYPE_B[3:]]
    samples = ModelSamples(np.tile(theta_true, (3, 1)), orders, noise_variance=0.01)
    mb = model_based_cost(samples, ThesisIntegrator(), [0.1, 0.2], SPEC, noise="exact")
    exact = make_plant("prototype").expected_return(ThesisIntegrator(), [0.1, 0.2], SPEC)
    np.testing.assert_allclose(mb.mean, exact, rtol=1e-12)
    assert np.all(mb.unstable_fraction == 1.0)  # both thetas are outside the stability interval


def test_sampled_noise_averages_to_the_exact_noise_term_and_is_seeded():
    """noise='sample': one noisy run per model; over 4000 copies of the true model the mean
    return is the closed-form expectation (within 4 standard errors), the same draw serves
    every theta, and a seed repeats it."""
    orders = Orders(na=4, nb=2, nk=3)
    theta_true = np.r_[PROTOTYPE_A[1:], PROTOTYPE_B[3:]]
    samples = ModelSamples(np.tile(theta_true, (4000, 1)), orders, noise_variance=0.01)  # the plant's
    thetas = [0.0, 0.1, 0.2]
    mb = model_based_cost(samples, ThesisIntegrator(), thetas, SPEC, noise="sample", random_state=3)
    exact = make_plant("prototype").expected_return(ThesisIntegrator(), thetas, SPEC)
    se = np.sqrt(mb.var / 4000)
    assert np.all(np.abs(mb.mean - exact) < 4 * se) and np.all(mb.var > 0)
    again = model_based_cost(samples, ThesisIntegrator(), thetas[1:], SPEC, noise="sample", random_state=3)
    np.testing.assert_array_equal(again.returns, mb.returns[:, 1:])  # common random numbers across thetas
    other = model_based_cost(samples, ThesisIntegrator(), thetas, SPEC, noise="sample", random_state=4)
    assert not np.allclose(other.returns, mb.returns)
    with pytest.raises(ValueError, match="'none', 'exact' or 'sample'"):
        model_based_cost(samples, ThesisIntegrator(), thetas, SPEC, noise="noisy")


def test_model_free_variances_against_the_exact_variance(rng):
    """Var of the window mean has a closed form for Gaussian y: Var(x'Wx) = 2 tr((W S)^2) + 4 m'WSWm."""
    theta = 0.1
    det = simulate(PROTOTYPE_B, PROTOTYPE_A, ThesisIntegrator(), [theta], 50)
    m = det.y[0] - 1.0
    imp = np.r_[1.0, np.zeros(49)]
    h = simulate(PROTOTYPE_B, PROTOTYPE_A, ThesisIntegrator(), [theta], 50, 0.0, noise=imp).y[0]
    G = np.array([[h[t - k] if t >= k else 0.0 for k in range(50)] for t in range(50)])
    S = 0.01 * G @ G.T
    W = np.diag(SPEC.weights())
    exact_var = 2 * np.trace(W @ S @ W @ S) + 4 * m @ W @ S @ W @ m
    plant = make_plant("prototype", random_state=1)
    est = [model_free_estimate((plant.run(ThesisIntegrator(), theta, 50).y - 1) ** 2, SPEC, theta) for _ in range(3000)]
    means = np.array([e.mean for e in est])
    assert abs(means.var() / exact_var - 1) < 0.1
    seed_var = np.mean([e.var_thesis for e in est])
    corr_var = np.mean([e.var_mean for e in est])
    # the thesis's variance is far off the variance of the mean; the corrected one is much closer
    assert abs(np.log(corr_var / exact_var)) < abs(np.log(seed_var / exact_var))


def test_the_quadratic_shortcut_equals_the_general_cost_path_and_a_cost_of_u_gets_u(rng):
    # the built-in quadratic cost skips u and sums (y - r)^2 in one pass; a custom cost gets the full loop
    from mixtune.policies import PI

    plant = make_plant("prototype", random_state=0)
    u = rng.standard_normal(200)
    samples = ARX(na=4, nb=4, kernel="tc").fit(u, plant.identify(u)).sample(50, random_state=1)
    theta = np.column_stack([np.linspace(-0.1, 0.2, 7), np.linspace(0.0, 0.15, 7)])
    fast = model_based_cost(samples, PI(), theta, ReturnSpec(T=10, L=50))
    same = model_based_cost(samples, PI(), theta, ReturnSpec(T=10, L=50, cost=lambda y, u, r: (y - r) ** 2 + 0.0 * u))
    ok = fast.returns < 1e100
    np.testing.assert_allclose(fast.returns[ok], same.returns[ok], rtol=1e-12)
    with_u = model_based_cost(samples, PI(), theta, ReturnSpec(T=10, L=50, cost=lambda y, u, r: (y - r) ** 2 + u**2))
    assert np.all(with_u.returns[ok] > fast.returns[ok])
    np.testing.assert_array_equal(fast.unstable_fraction, same.unstable_fraction)


def test_an_input_weight_enters_every_model_based_return():
    """With ``u_weight`` the noise-free, the noisy and the exact model-based returns all count the
    input: the exact one is the mean of many noisy ones, and each equals the loop's own cost."""
    from mixtune.closed_loop import simulate
    from mixtune.costs import ReturnSpec
    from mixtune.estimate import model_based_cost
    from mixtune.plants import make_plant
    from mixtune.policies import ThesisIntegrator
    from mixtune.sysid import ARX

    plant = make_plant("prototype", random_state=1)
    u = np.random.default_rng(2).standard_normal(200)
    est = ARX(na=2, nb=2, nk=1, kernel=None).fit(u, plant.identify(u))
    samples = est.sample(40, random_state=3)
    theta = np.array([[0.05], [0.12]])
    spec = ReturnSpec(T=10, L=50, u_weight=0.5)
    none = model_based_cost(samples, ThesisIntegrator(), theta, spec, noise="none")
    num, den = samples.input_polynomials()
    tr = simulate(num, den, ThesisIntegrator(), theta, spec.L, 1.0)
    np.testing.assert_allclose(none.returns, spec.returns((tr.y - 1) ** 2 + 0.5 * tr.u**2))
    exact = model_based_cost(samples, ThesisIntegrator(), theta, spec, noise="exact", noise_variance=0.04)
    runs = [model_based_cost(samples, ThesisIntegrator(), theta, spec, noise="sample", noise_variance=0.04,
                             random_state=s).returns for s in range(300)]
    mc, se = np.mean(runs, axis=0), np.std(runs, axis=0) / np.sqrt(len(runs))
    assert np.all(np.abs(mc - exact.returns) < 4.5 * se + 1e-12)
    assert np.all(exact.returns > none.returns)
