import numpy as np
import pytest

from mixtune.fusion import THESIS_DESIGN, FusionGP, GPDesign


def test_recovers_the_minimum_of_a_smooth_curve():
    th = np.linspace(0, 1, 9)
    y = 2.0 + 5 * (th - 0.37) ** 2
    gp = FusionGP((0, 1), GPDesign(warp="none", prior_mean="high")).fit(th, y, np.full(9, 1e-6))
    assert abs(gp.theta_star_[0] - 0.37) < 0.01
    m, v = gp.predict(th[:, None])
    np.testing.assert_allclose(m, y, atol=1e-2)


def test_per_point_noise_weights_the_points():
    # a precise point and a very noisy contradicting one at the same theta: the mean follows the precise one
    th = np.array([0.2, 0.2, 0.8])
    y = np.array([1.0, 10.0, 3.0])
    gp = FusionGP((0, 1), GPDesign(warp="none")).fit(th, y, np.array([1e-4, 1e4, 1e-4]))
    m, _ = gp.predict([[0.2]])
    assert abs(m[0] - 1.0) < 0.1


def test_log_warp_avoids_the_raw_scale_ringing_of_the_prototype_grid():
    # SPEC section 7: the raw-scale GP on the thesis's grid puts theta* near 0.36, the log-scale fit does not
    th = np.arange(0, 0.51, 0.1)
    j = np.array([10.10, 8.247, 12.71, 277.2, 1.1e4, 3.9e5])
    var = (0.05 * j) ** 2
    raw = FusionGP((0, 0.5), THESIS_DESIGN).fit(th, j, var)
    log = FusionGP((0, 0.5), GPDesign(warp="log")).fit(th, j, var)
    assert raw.theta_star_[0] > 0.3
    assert 0.08 < log.theta_star_[0] < 0.16


def test_model_prior_mean_is_used_away_from_data():
    grid = np.linspace(0, 1, 11)
    curve = 1 + 10 * (grid - 0.5) ** 2
    gp = FusionGP((0, 1), GPDesign(warp="none", prior_mean="model")).fit([[0.1]], [1.0 + 10 * 0.16], [1e-6], prior_points=(grid, curve))
    m, _ = gp.predict([[0.9]])
    assert abs(m[0] - (1 + 10 * 0.16)) < 0.5  # far from the point the prior curve speaks


def test_bad_input():
    with pytest.raises(ValueError, match="NaN"):
        FusionGP().fit([0.1, 0.2], [1.0, np.nan], [1.0, 1.0])
    with pytest.raises(ValueError, match="positive costs"):
        FusionGP(design=GPDesign(warp="log")).fit([0.1, 0.2], [1.0, -1.0], [1.0, 1.0])
    with pytest.raises(ValueError, match="same non-zero length"):
        FusionGP().fit([0.1, 0.2], [1.0], [1.0])
    with pytest.raises(ValueError, match="lo < hi"):
        FusionGP(bounds=(1, 0)).fit([0.1], [1.0], [1.0])
    with pytest.raises(ValueError, match="prior_points"):
        FusionGP(design=GPDesign(prior_mean="model")).fit([0.1], [1.0], [1.0])
    with pytest.raises(ValueError, match="warp"):
        GPDesign(warp="sqrt")


def test_theta_star_in_two_dimensions_is_the_continuous_minimiser_not_a_sobol_point():
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 1, (40, 2))
    y = (x[:, 0] - 0.3) ** 2 + 2 * (x[:, 1] - 0.62) ** 2 + 1 + 0.001 * rng.standard_normal(40)
    gp = FusionGP(((0, 1), (0, 1)), GPDesign(warp="log")).fit(x, y, np.full(40, 1e-6))
    np.testing.assert_allclose(gp.theta_star_, [0.3, 0.62], atol=0.01)
    cand = gp._candidates(np.array([[0.0, 1.0], [0.0, 1.0]]))
    assert np.min(np.linalg.norm(cand - gp.theta_star_, axis=1)) > 1e-6  # optimize_acqf moved it off the set
    m_star, _ = gp.predict(gp.theta_star_[None, :], warped=True)
    m_cand, _ = gp.predict(cand, warped=True)
    assert m_star[0] <= m_cand.min()


def test_the_log_variance_of_a_diverged_estimate_is_large_not_nan():
    from mixtune.fusion import log_variance

    mean, var = np.array([2.0, 4.0]), np.array([0.4, 1.6])
    np.testing.assert_array_equal(log_variance(mean, var), var / mean**2)  # the delta method, bit for bit
    # a cost whose square overflows: its finite variance is 0 relative to it
    assert log_variance(np.array([1e200]), np.array([1e300]))[0] == 0.0
    # a variance that overflowed (inf over inf is NaN): the largest finite relative variance, at least 1
    got = log_variance(np.array([2.0, 1e201, 3.0]), np.array([0.4, np.inf, 27.0]))
    np.testing.assert_allclose(got, [0.1, 3.0, 3.0])
    assert log_variance(np.array([2.0, 1e201]), np.array([0.4, np.inf]))[1] == 1.0


def test_a_log_warped_fit_takes_a_variance_that_overflowed_as_log_variance_does():
    """Sampled models whose loops diverge past theta = 0.2 give returns up to 1e150, whose variance
    overflows to inf (a suite pair whose model has too long a delay did). The log-warped fit takes
    it as :func:`log_variance` fills it (the largest finite relative variance, at least 1), exactly as
    a fit given a relative variance of 1 there; the raw-scale fit refuses it."""
    th = np.linspace(0.0, 0.5, 11)
    y = np.where(th <= 0.2, 10.0 - 5 * th, 10.0 ** (20 * th + 140))
    var = np.where(th <= 0.2, 0.01, np.inf)
    a = FusionGP((0, 0.5), GPDesign(warp="log")).fit(th, y, var)
    b = FusionGP((0, 0.5), GPDesign(warp="log")).fit(th, y, np.where(th <= 0.2, 0.01, y**2))
    np.testing.assert_allclose(a.predict(th[:, None], warped=True)[0], b.predict(th[:, None], warped=True)[0], rtol=1e-10)
    assert a.theta_star_[0] <= 0.2
    with pytest.raises(ValueError, match="NaN/inf"):
        FusionGP((0, 0.5), GPDesign(warp="none")).fit(th, np.minimum(y, 1e6), var)
