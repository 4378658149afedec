import control
import numpy as np
import pytest
from scipy.signal import lfilter
from scipy.stats import norm

from mixtune.sysid import ARX, FIR, ModelSamples, Orders, PolynomialModel, from_transfer_function, sample_gaussian
from mixtune.sysid._polynomial import batched_lfilter, batched_polymul
from mixtune._validation import NotFittedError


def test_impulse_response_matches_python_control():
    m = PolynomialModel(a=[1, -1.41833, 1.58939, -1.31608, 0.88642], b=[0, 0, 0, 0.28261, 0.50666])
    sys = m.to_transfer_function()
    t, g = control.impulse_response(sys, T=np.arange(30))
    np.testing.assert_allclose(m.impulse_response(30), np.squeeze(g), atol=1e-12)


def test_transfer_function_round_trip(prototype_data):
    u, y = prototype_data
    est = ARX(na=4, nb=2, nk=3).fit(u, y)
    back = from_transfer_function(est.to_transfer_function())
    np.testing.assert_allclose(back.impulse_response(50), est.impulse_response(50), atol=1e-12)
    np.testing.assert_allclose(back.simulate(u), est.simulate(u), atol=1e-10)


def test_from_transfer_function_rejects_bad_input():
    with pytest.raises(ValueError, match="continuous-time"):
        from_transfer_function(control.tf([1], [1, 1]))
    with pytest.raises(ValueError, match="improper"):
        from_transfer_function(control.tf([1, 0, 0], [1, 0.5], 1))
    with pytest.raises(TypeError):
        from_transfer_function("G")


def test_sampling_is_reproducible_and_matches_posterior(prototype_data):
    u, y = prototype_data
    m = ARX(na=4, nb=2, nk=3, kernel="tc").fit(u, y)
    s1 = m.sample(20000, random_state=7)
    s2 = m.sample(20000, random_state=7)
    np.testing.assert_array_equal(s1.parameters, s2.parameters)
    assert not np.array_equal(s1.parameters, m.sample(20000, random_state=8).parameters)
    np.testing.assert_allclose(s1.parameters.mean(0), m.parameters_, atol=4 * np.sqrt(np.diag(m.covariance_).max() / 20000))
    np.testing.assert_allclose(np.cov(s1.parameters.T), m.covariance_, atol=0.05 * np.abs(m.covariance_).max())


def test_sampled_impulse_responses_equal_per_model_filtering(prototype_data):
    u, y = prototype_data
    m = ARX(na=4, nb=2, nk=3).fit(u, y)
    s = m.sample(5, random_state=0)
    ir = s.impulse_responses(25)
    polys = s.polynomials
    for i in range(5):
        np.testing.assert_allclose(ir[i], lfilter(polys["b"][i], polys["a"][i], np.eye(1, 25)[0]), atol=1e-12)


def test_unstable_fraction_matches_normal_probability():
    # AR(1) denominator 1 + a z^-1 with a ~ N(-0.9, 0.1^2): unstable iff |a| >= 1
    orders = Orders(na=1, nb=1, nk=1)
    theta = sample_gaussian([-0.9, 1.0], np.diag([0.01, 0.0]), 100_000, random_state=3)
    frac = ModelSamples(theta, orders).unstable_fraction
    exact = norm.cdf(-1, loc=-0.9, scale=0.1) + norm.sf(1, loc=-0.9, scale=0.1)
    assert abs(frac - exact) < 4 * np.sqrt(exact * (1 - exact) / 100_000)


def test_batched_helpers_match_scipy(rng):
    num = rng.standard_normal((3, 4))
    den = np.column_stack([np.ones(3), 0.3 * rng.standard_normal((3, 2))])
    x = rng.standard_normal(40)
    out = batched_lfilter(num, den, x)
    for i in range(3):
        np.testing.assert_allclose(out[i], lfilter(num[i], den[i], x), atol=1e-12)
    p, q = rng.standard_normal((2, 3)), rng.standard_normal((2, 5))
    np.testing.assert_allclose(batched_polymul(p, q)[1], np.convolve(p[1], q[1]))


def test_fir_samples_are_always_stable(prototype_data):
    u, y = prototype_data
    m = FIR(n=20, kernel="tc").fit(u, y)
    assert m.unstable_fraction(500, random_state=0) == 0.0


def test_unfitted_estimator_says_so():
    with pytest.raises(NotFittedError, match="fit"):
        FIR().sample(3)


def test_to_dict_has_required_fields(prototype_data):
    u, y = prototype_data
    d = ARX(na=4, nb=2, nk=3, kernel="tc").fit(u, y).to_dict()
    for key in ("model", "kernel", "orders", "impulse_response", "noise_variance", "hyperparameters",
                "log_marginal_likelihood", "parameters", "covariance", "a", "b"):
        assert key in d
    assert len(d["impulse_response"]) == 100 and d["a"][0] == 1.0 and "c" not in d


def test_schur_cohn_stability_matches_eigenvalues(rng):
    from mixtune.sysid._polynomial import batched_is_stable

    den = np.column_stack([np.ones(4000), 0.6 * rng.standard_normal((4000, 6))])
    by_roots = np.array([np.abs(np.roots(d)).max() < 1 for d in den])
    assert 0.05 < by_roots.mean() < 0.95
    np.testing.assert_array_equal(batched_is_stable(den), by_roots)
