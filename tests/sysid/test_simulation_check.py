"""The simulation check: do later records contradict the sampled models?"""

import numpy as np
import pytest

from mixtune.errors import MixtuneError
from mixtune.plants import PROTOTYPE_A, PROTOTYPE_B, DriftingPlant, LTIPlant
from mixtune.policies import ThesisIntegrator
from mixtune.sysid import ARX, ModelSamples, gain_check, simulation_check

NOISE = 0.01


def _posterior(n=100, seed=0):
    rng = np.random.default_rng(seed)
    u = rng.standard_normal(n)
    y = LTIPlant(PROTOTYPE_B, PROTOTYPE_A, NOISE, rng).identify(u)
    return ARX(na=4, nb=4, nk=1, kernel=None).fit(u, y)


def _runs_of_posterior_plants(est, rng, runs: int, n: int):
    """``(u, y)`` of ``runs`` records of ``n`` samples, each of a plant drawn afresh from the same
    posterior, with output noise of variance ``NOISE``."""
    for _ in range(runs):
        truth = est.sample(1, random_state=rng)
        u = rng.standard_normal(n)
        yield u, truth.simulate(u)[0] + np.sqrt(NOISE) * rng.standard_normal(n)


def test_sampled_models_simulate_as_their_polynomials():
    est = _posterior()
    s = est.sample(3, random_state=1)
    u = np.random.default_rng(2).standard_normal(40)
    one = ModelSamples(s.parameters[1:2], s.orders)
    from scipy.signal import lfilter

    num, den = one.input_polynomials()
    np.testing.assert_allclose(s.simulate(u)[1], lfilter(num[0], den[0], u), atol=1e-12)


def test_the_check_is_chi_square_when_the_plant_is_one_of_the_sampled_models():
    est = _posterior()
    samples = est.sample(2000, random_state=0)
    rng = np.random.default_rng(5)
    p = []
    for u, y in _runs_of_posterior_plants(est, rng, 300, 30):
        d2, n, pi = simulation_check(samples, [(u, y)], NOISE)
        assert n == 30
        p.append(pi)
    rate = np.mean(np.array(p) < 0.05)
    assert abs(rate - 0.05) < 4 * np.sqrt(0.05 * 0.95 / 300)
    # and the p-values are uniform, not only right at 5 %
    assert np.mean(np.array(p) < 0.5) == pytest.approx(0.5, abs=0.1)


def test_an_estimated_noise_variance_makes_the_check_an_f_test_without_the_models_spread():
    from scipy import stats

    est = _posterior()
    same = ModelSamples(np.repeat(est.parameters_[None, :], 3, axis=0), est.orders_)  # no spread
    rng = np.random.default_rng(3)
    u = rng.standard_normal(40)
    y = same.simulate(u)[0] + 0.12 * rng.standard_normal(40)
    d2, n, p = simulation_check(same, [(u, y)], NOISE, noise_dof=25)
    assert d2 == pytest.approx(np.sum((y - same.simulate(u)[0]) ** 2) / NOISE)
    assert p == pytest.approx(stats.f.sf(d2 / n, n, 25), rel=0.02)
    assert p > simulation_check(same, [(u, y)], NOISE)[2]


def test_the_check_holds_its_level_when_the_noise_variance_is_an_estimate():
    # the plant is one of the sampled models; the check is given the noise variance as a
    # residual of 20 degrees of freedom estimates it: chi-square alone rejects far too often
    est = _posterior()
    samples = est.sample(1000, random_state=0)
    rng = np.random.default_rng(7)
    plain, aware = [], []
    for u, y in _runs_of_posterior_plants(est, rng, 300, 40):
        estimate = NOISE * rng.chisquare(20) / 20
        plain.append(simulation_check(samples, [(u, y)], estimate)[2])
        aware.append(simulation_check(samples, [(u, y)], estimate, noise_dof=20)[2])
    tol = 4 * np.sqrt(0.05 * 0.95 / 300)
    assert np.mean(np.array(plain) < 0.05) > 0.05 + tol
    assert abs(np.mean(np.array(aware) < 0.05) - 0.05) < tol
    assert np.mean(np.array(aware) < 0.5) == pytest.approx(0.5, abs=0.1)


def test_the_gain_check_is_standard_normal_when_the_plant_is_one_of_the_sampled_models():
    est = _posterior()
    samples = est.sample(2000, random_state=0)
    rng = np.random.default_rng(6)
    z, p = [], []
    for u, y in _runs_of_posterior_plants(est, rng, 300, 30):
        _, zi, pi = gain_check(samples, [(u, y)], NOISE)
        z.append(zi)
        p.append(pi)
    assert abs(np.mean(np.array(p) < 0.05) - 0.05) < 4 * np.sqrt(0.05 * 0.95 / 300)
    assert np.mean(z) == pytest.approx(0.0, abs=4 / np.sqrt(300)) and np.std(z) == pytest.approx(1.0, abs=0.15)


def _well_identified(seed):
    """A plant and its model from 2000 samples: the models' spread is small, the residual is the noise."""
    rng = np.random.default_rng(seed)
    u = rng.standard_normal(2000)
    plant = LTIPlant(PROTOTYPE_B, PROTOTYPE_A, NOISE, rng)
    est = ARX(na=10, nb=10, nk=1, kernel="tc").fit(u, plant.identify(u))
    return rng, plant, est, est.sample(1000, random_state=0)


def test_the_gain_check_measures_a_gain_change_in_closed_loop():
    rng, plant, est, samples = _well_identified(3)
    theta = np.array([[0.13]])
    for gain in (0.8, 1.3):
        drifted = DriftingPlant(PROTOTYPE_B, PROTOTYPE_A, gain, NOISE, rng)
        runs = [drifted.run(ThesisIntegrator(), theta, 50) for _ in range(4)]
        g, z, p = gain_check(samples, [(r.u, r.y) for r in runs], est.output_noise_variance_)
        se = g / z  # the estimate's standard error
        assert abs(g - (gain - 1)) < 3 * se < 0.1 and p < 1e-4
    right = [plant.run(ThesisIntegrator(), theta, 50) for _ in range(4)]
    g, z, p = gain_check(samples, [(r.u, r.y) for r in right], est.output_noise_variance_)
    assert abs(z) < 3 and abs(g) < 0.1


def test_a_closed_loop_run_of_the_right_plant_passes_and_a_drifted_gain_does_not():
    rng, plant, est, samples = _well_identified(1)
    policy = ThesisIntegrator()
    runs = [plant.run(policy, np.array([[0.13]]), 50) for _ in range(3)]
    d2, n, p = simulation_check(samples, [(r.u, r.y) for r in runs], est.output_noise_variance_)
    assert n == 150 and p > 0.01 and d2 / n == pytest.approx(1.0, abs=0.35)
    # the same loop after the plant's gain grew by 30 %: the cost moves a few per cent, the outputs do not lie
    drifted = DriftingPlant(PROTOTYPE_B, PROTOTYPE_A, 1.3, NOISE, rng)
    r = drifted.run(policy, np.array([[0.13]]), 50)
    assert simulation_check(samples, [(r.u, r.y)], est.output_noise_variance_)[2] < 1e-6


def test_bad_arguments_are_refused():
    samples = _posterior().sample(10, random_state=0)
    u = np.ones(20)
    with pytest.raises(MixtuneError, match="noise_variance=0.0 must be a positive"):
        simulation_check(samples, [(u, u)], 0.0)
    with pytest.raises(MixtuneError, match="at least 2 sampled models"):
        simulation_check(ModelSamples(samples.parameters[:1], samples.orders), [(u, u)], NOISE)
    with pytest.raises(ValueError, match="20 samples but `y` has 19"):
        simulation_check(samples, [(u, u[:-1])], NOISE)
    assert simulation_check(samples, [], NOISE) == (0.0, 0, 1.0)
    assert gain_check(samples, [], NOISE) == (0.0, 0.0, 1.0)
    with pytest.raises(MixtuneError, match="noise_variance=-1.0 must be a positive"):
        gain_check(samples, [(u, u)], -1.0)


def _ar1_correlation(a):
    from scipy.linalg import toeplitz

    return lambda n: toeplitz(a ** np.arange(n))


def _coloured(rng, n, a, variance):
    """Stationary AR(1) noise of marginal ``variance``."""
    from scipy.signal import lfilter

    w = rng.standard_normal(n + 200)
    return np.sqrt(variance) * lfilter([np.sqrt(1 - a**2)], [1.0, -a], w)[200:]


@pytest.mark.parametrize("check", [simulation_check, gain_check])
def test_the_checks_are_calibrated_on_coloured_noise_given_its_correlation(check):
    """AR(1) output noise with pole 0.9 on a well-identified plant: taken for white, both checks
    reject far more often than their level; given the noise's correlation, at it. The input is
    slow, as a closed loop's is, so that the gain check sees the noise's slow part."""
    from scipy.signal import lfilter

    rng, plant, est, samples = _well_identified(4)
    white, coloured = [], []
    for i in range(300):
        u = lfilter([0.3], [1.0, -0.9], rng.standard_normal(40))
        y = LTIPlant(PROTOTYPE_B, PROTOTYPE_A).identify(u) + _coloured(rng, 40, 0.9, NOISE)
        white.append(check(samples, [(u, y)], NOISE)[2])
        coloured.append(check(samples, [(u, y)], NOISE, _ar1_correlation(0.9))[2])
    assert abs(np.mean(np.array(coloured) < 0.05) - 0.05) < 4 * np.sqrt(0.05 * 0.95 / 300)
    assert np.mean(np.array(white) < 0.05) > 0.2


def test_a_correlation_of_the_wrong_size_is_refused():
    est = _posterior()
    u = np.random.default_rng(1).standard_normal(20)
    with pytest.raises(MixtuneError, match="20 x 20"):
        simulation_check(est.sample(10, random_state=0), [(u, est.simulate(u))], NOISE, lambda n: np.eye(n + 1))
