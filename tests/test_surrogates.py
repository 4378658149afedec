"""The surrogates that learn how far to trust the model, and their selection."""

import numpy as np
import pytest

from mixtune.errors import MixtuneError
from mixtune.surrogates import SURROGATES, SourceData, fit_surrogate, prequential_score, select

BOX = np.array([[0.0, 0.5]])
GRID = np.linspace(0.0, 0.5, 101)[:, None]


def model(th):
    return 1.0 + 40.0 * (np.asarray(th)[:, 0] - 0.2) ** 2


def data(plant, n=30, noise_sd=0.02, seed=0, misfit=0.0):
    rng = np.random.default_rng(seed)
    qt = rng.uniform(0.0, 0.5, n)[:, None]
    ql = plant(qt) + noise_sd * rng.standard_normal(n)
    return SourceData(BOX, GRID, model(GRID), np.full(GRID.shape[0], 1e-4), qt, ql, np.full(n, noise_sd**2), misfit)


def test_cokriging_recovers_a_known_correlation_and_offset():
    d = data(lambda t: 0.7 * model(t) + 0.3)
    s = fit_surrogate("cokriging", d)
    assert s.params["rho"] == pytest.approx(0.7, abs=0.03)
    assert s.params["c"] == pytest.approx(0.3, abs=0.05)
    # and it predicts the plant, not the model, between the queries
    m, _ = s.predict_log(GRID)
    np.testing.assert_allclose(m, 0.7 * model(GRID) + 0.3, atol=0.03)


def test_the_two_task_gp_learns_a_positive_correlation():
    d = data(lambda t: 0.7 * model(t) + 0.3)
    s = fit_surrogate("two-task", d)
    assert s.params["correlation"] > 0.9
    m, _ = s.predict_log(GRID)
    np.testing.assert_allclose(m, 0.7 * model(GRID) + 0.3, atol=0.05)


def test_without_queries_the_discrepancy_prior_is_the_model_with_its_prior_spread():
    d = data(model, n=0, misfit=0.2)
    s = fit_surrogate("discrepancy", d)
    m, v = s.predict_log(GRID)
    np.testing.assert_allclose(m, model(GRID), atol=1e-9)
    np.testing.assert_allclose(np.sqrt(v), d.discrepancy_prior_sd, rtol=1e-6)
    assert d.discrepancy_prior_sd == pytest.approx(0.4 + 0.5 * 0.2)


def test_the_guard_amplitude_counts_how_the_discrepancy_varies_not_its_level():
    """A plant whose cost is the model's times exp(-1.4) everywhere: the acquisition's GP widens
    to the queries' RMS discrepancy (1.4), the safety guard's keeps the prior (0.4), and both
    learn the level and predict the plant at the queries."""
    d = data(lambda t: model(t) - 1.4, n=4, noise_sd=0.01)
    wide, guard = fit_surrogate("discrepancy", d), fit_surrogate("guard", d)
    assert wide.params["discrepancy_sd"] == pytest.approx(1.4, abs=0.02)
    assert guard.params["discrepancy_sd"] == pytest.approx(0.4, abs=1e-6)
    for s in (wide, guard):
        np.testing.assert_allclose(s.predict_log(d.q_theta)[0], model(d.q_theta) - 1.4, atol=0.03)
    assert guard.params["c"] == pytest.approx(-1.4, abs=0.3)  # the level is the constant's
    # queries that agree lengthen a learned lengthscale; the guard's is capped at the prior's median
    ls = {s.name: float(s.model.covar_module.base_kernel.lengthscale.detach()) for s in (wide, guard)}
    assert ls["guard"] <= 0.25 + 1e-9 < ls["discrepancy"]
    assert 0.3 < np.sqrt(guard.predict_log(np.array([[0.5]]))[1][0]) <= 0.4 + 1e-6  # far from the queries: the prior


def test_the_prequential_score_is_the_sum_of_one_step_predictive_log_densities():
    d = data(lambda t: model(t) + 0.1, n=3)
    total = 0.0
    for i in range(3):
        m, v = fit_surrogate("discrepancy", d.first(i)).predict_log(d.q_theta[i : i + 1])
        s2 = v[0] + d.q_var[i]
        total += -0.5 * np.log(2 * np.pi * s2) - 0.5 * (d.q_log[i] - m[0]) ** 2 / s2
    assert prequential_score("discrepancy", d) == pytest.approx(total, rel=1e-9)


def test_a_right_model_is_trusted_and_a_wrong_one_is_discounted():
    right, _ = select(data(model, n=4, seed=1))
    assert right.name == "data"
    wrong, scores = select(data(lambda t: 0.5 * model(t) + 1.0, n=4, seed=1))
    assert wrong.name in ("discrepancy", "cokriging") and scores["data"] < scores[wrong.name] - 10


def test_select_without_queries_uses_the_preferred_surrogate_and_caches_fits():
    d = data(model, n=0)
    fits = {}
    s, scores = select(d, fits=fits)
    assert s.name == "data" and scores == {} and ("data", 0) in fits
    d3 = data(model, n=3)
    fits = {}
    select(d3, fits=fits)
    assert {(c, i) for c in ("data", "discrepancy", "cokriging") for i in range(3)} <= set(fits)


def test_bad_sources_are_refused():
    with pytest.raises(MixtuneError, match="positive and finite"):
        SourceData.from_costs(BOX, GRID, -model(GRID), np.ones(101), np.zeros((0, 1)), [], [])
    with pytest.raises(MixtuneError, match="unknown surrogate"):
        fit_surrogate("kriging", data(model, n=2))
    no_model = SourceData.from_costs(BOX, None, None, None, [[0.1]], [8.0], [0.1])
    with pytest.raises(MixtuneError, match="need a model-based curve"):
        fit_surrogate("discrepancy", no_model)
    assert select(no_model)[0].name == "data"
    assert set(SURROGATES) == {"data", "posterior", "discrepancy", "cokriging", "two-task"}


def test_the_posterior_surrogate_conditions_the_sampled_models_on_a_query_in_closed_form():
    """Models ``log J = m + a`` with ``a ~ N(0, 0.1^2)``; one query reads ``m + 0.1`` at 0.2.
    Far from the query only the shared ``a`` moves: by ``va / (va + vd + vq)`` of the reading."""
    a = 0.1 * np.random.default_rng(0).standard_normal(500)
    samples = model(GRID)[None, :] + a[:, None]
    q = np.array([[0.2]])
    d = SourceData(BOX, GRID, samples.mean(axis=0), np.full(101, 1e-4), q, model(q) + 0.1, np.array([1e-4]), 0.0,
                   samples)
    m, v = fit_surrogate("posterior", d).predict_log(GRID)
    va, vd, vq = np.var(a, ddof=1), 0.02**2, 1e-4
    shift = m - samples.mean(axis=0)
    assert shift[-1] == pytest.approx(va * (0.1 - a.mean()) / (va + vd + vq), rel=0.03)
    assert shift[40] == pytest.approx((va + vd) * (0.1 - a.mean()) / (va + vd + vq), rel=0.03)
    assert np.sqrt(v[40]) < 0.011 < np.sqrt(v[-1])


def test_the_model_check_is_chi_square_when_the_plant_is_one_of_the_sampled_models():
    from mixtune.surrogates import model_check

    rng = np.random.default_rng(3)
    # sampled models: log J = m + a + b theta, correlated across theta
    coef = rng.standard_normal((400, 2)) * [0.1, 0.3]
    samples = model(GRID)[None, :] + coef[:, :1] + coef[:, 1:] * GRID[:, 0][None, :]
    q = np.array([[0.05], [0.2], [0.4]])
    qv = np.full(3, 0.02**2)
    rejected = []
    for _ in range(400):
        c = rng.standard_normal(2) * [0.1, 0.3]  # the plant: a fresh draw from the same posterior
        y = model(q) + c[0] + c[1] * q[:, 0] + 0.02 * rng.standard_normal(3)
        d = SourceData(BOX, GRID, samples.mean(axis=0), samples.var(axis=0), q, y, qv, 0.0, samples)
        rejected.append(model_check(d)[2] < 0.05)
    rate = np.mean(rejected)
    assert abs(rate - 0.05) < 4 * np.sqrt(0.05 * 0.95 / 400)
    # a plant 0.5 (in log J) away from every sampled model is rejected, and select(rule='check') then
    # leaves the model-trusting surrogate
    d = SourceData(BOX, GRID, samples.mean(axis=0), samples.var(axis=0), q, model(q) + 0.5, qv, 0.0, samples)
    assert model_check(d)[2] < 1e-3
    s, scores = select(d, rule="check")
    assert s.name in ("discrepancy", "cokriging") and scores["model_check_p"] < 1e-3
    ok = SourceData(BOX, GRID, samples.mean(axis=0), samples.var(axis=0), q, model(q), qv, 0.0, samples)
    assert select(ok, rule="check")[0].name == "data"
    with pytest.raises(MixtuneError, match="rule="):
        select(ok, rule="vote")


BOX2 = np.array([[0.0, 1.0], [-1.0, 1.0]])


def bowl2(th):
    th = np.atleast_2d(th)
    return 1.0 + 3.0 * (th[:, 0] - 0.6) ** 2 + 2.0 * (th[:, 1] + 0.2) ** 2


def data2(plant, n=12, noise_sd=0.02, seed=0):
    from scipy.stats import qmc

    grid = BOX2[:, 0] + qmc.Sobol(2, seed=1).random(64) * (BOX2[:, 1] - BOX2[:, 0])
    rng = np.random.default_rng(seed)
    qt = BOX2[:, 0] + rng.uniform(size=(n, 2)) * (BOX2[:, 1] - BOX2[:, 0])
    ql = plant(qt) + noise_sd * rng.standard_normal(n)
    return SourceData(BOX2, grid, bowl2(grid), np.full(64, 1e-4), qt, ql, np.full(n, noise_sd**2))


def test_in_two_dimensions_the_model_curve_is_a_smooth_interpolant_of_the_model_points():
    from mixtune.surrogates import model_curve

    d = data2(bowl2, n=0)
    off = np.random.default_rng(3).uniform(size=(200, 2)) * [1.0, 2.0] + [0.0, -1.0]  # between the points
    np.testing.assert_allclose(model_curve(d)(d.mb_theta), d.mb_log, atol=0.02)
    np.testing.assert_allclose(model_curve(d)(off), bowl2(off), atol=0.05)


def test_in_two_dimensions_the_model_prior_surrogates_learn_the_offset_and_the_slope():
    d = data2(lambda t: bowl2(t) + 0.4)
    s = fit_surrogate("discrepancy", d)
    # the offset is shared between the learned constant and the smooth discrepancy GP
    assert 0.2 < s.params["c"] < 0.6
    np.testing.assert_allclose(s.discrepancy(d.mb_theta), 0.4, atol=0.05)
    ck = fit_surrogate("cokriging", data2(lambda t: 0.5 * bowl2(t) + 0.3, n=20))
    assert ck.params["rho"] == pytest.approx(0.5, abs=0.05)
    inner = d.mb_theta[np.all((d.mb_theta > [0.1, -0.8]) & (d.mb_theta < [0.9, 0.8]), axis=1)]
    np.testing.assert_allclose(ck.predict_log(inner)[0], 0.5 * bowl2(inner) + 0.3, atol=0.05)
    with pytest.raises(MixtuneError, match="scalar theta"):
        fit_surrogate("posterior", SourceData(**{**d.__dict__, "mb_samples": np.zeros((3, 64))}))


def test_a_fit_whose_hyperparameters_break_the_covariance_keeps_the_prior(monkeypatch):
    # a fit that ends with a NaN outputscale (a run-away optimiser) would make every later
    # prediction raise NotPSDError: the prior's hyperparameters are kept instead, with a warning
    import botorch.fit
    import torch

    box = np.array([[0.0, 0.5]])
    th = np.linspace(0, 0.5, 11)[:, None]
    data = SourceData.from_costs(box, th, 8 + (th[:, 0] - 0.13) ** 2 * 50, np.full(11, 0.01),
                                 np.array([[0.1], [0.1]]), [8.2, 9.0], [0.02, 0.02])
    good = fit_surrogate("discrepancy", data)
    assert good.fit_warning_ is None

    def broken(mll, **kw):
        mll.model.covar_module.raw_outputscale.data.fill_(float("nan"))
        return mll

    monkeypatch.setattr(botorch.fit, "fit_gpytorch_mll", broken)
    s = fit_surrogate("discrepancy", data)
    assert "cannot predict" in s.fit_warning_
    m, v = s.predict_log(np.array([[0.1], [0.3]]))
    assert np.all(np.isfinite(m)) and np.all(np.isfinite(v)) and torch.isfinite(s.model.covar_module.outputscale)


def test_a_model_whose_simulation_diverges_does_not_break_the_guard():
    # an identified model that is unstable in simulation has a misfit of 1e16: uncapped, the
    # discrepancy prior's variance (1e33) swamps two queries at the same theta, and the guard's
    # covariance is not positive definite; capped, it is a wide but usable prior
    from mixtune.surrogates import MISFIT_CAP

    box = np.array([[0.0, 0.5]])
    th = np.linspace(0, 0.5, 11)[:, None]
    data = SourceData.from_costs(box, th, np.exp(169.0 - th[:, 0]), np.full(11, 1.0), np.array([[0.0], [0.0]]),
                                 [10.15, 10.14], [0.01, 0.03], misfit=8e16)
    assert data.discrepancy_prior_sd == pytest.approx(0.4 + 0.5 * MISFIT_CAP)
    for name in ("guard", "discrepancy", "cokriging"):
        m, v = fit_surrogate(name, data).predict_log(np.array([[0.0], [0.2]]))
        assert np.all(np.isfinite(m)) and np.all(np.isfinite(v))
        assert abs(m[0] - np.log(10.15)) < 0.05  # the queries pin the open loop's cost


def test_a_covariance_floating_point_cannot_factor_is_a_linear_algebra_error(monkeypatch):
    # the study treats LinAlgError as a failure on the data: it rejects the latest record and
    # goes on, instead of failing every later ask
    from linear_operator.utils.errors import NotPSDError

    box = np.array([[0.0, 0.5]])
    th = np.linspace(0, 0.5, 11)[:, None]
    data = SourceData.from_costs(box, th, 8 + th[:, 0], np.full(11, 0.01), np.array([[0.1]]), [8.2], [0.02])
    s = fit_surrogate("discrepancy", data)

    def fails(*a, **k):
        raise NotPSDError("Matrix not positive definite after repeatedly adding jitter up to 1.0e-03.")

    monkeypatch.setattr(s.model, "posterior", fails)
    with pytest.raises(np.linalg.LinAlgError, match="discrepancy surrogate's covariance is not positive definite"):
        s.predict_log(np.array([[0.2]]))


def test_the_band_s_calibration_is_the_mean_squared_standardised_prequential_error():
    from mixtune.surrogates import calibration

    # a discrepancy that jumps between the queries: the one-step predictions miss by many sds
    d = data(lambda t: model(t) + 0.6 * np.sign(np.sin(40 * np.asarray(t)[:, 0])), n=6, noise_sd=0.01)
    z2 = []
    for i in range(6):
        m, v = fit_surrogate("discrepancy", d.first(i)).predict_log(d.q_theta[i : i + 1])
        z2.append((d.q_log[i] - m[0]) ** 2 / (v[0] + d.q_var[i]))
    assert np.mean(z2) > 1.5
    assert calibration("discrepancy", d) == pytest.approx(np.mean(z2), rel=1e-9)
    # predictions that were no worse than their error bars leave the band as it is
    assert calibration("discrepancy", data(lambda t: model(t) + 0.02, n=3)) == 1.0
    assert calibration("discrepancy", data(model, n=0)) == 1.0


def test_in_two_dimensions_the_discrepancy_varies_on_each_axis_on_the_scale_the_model_s_cost_does():
    """The model's cost wiggles along one gain and is smooth along the other: the discrepancy
    kernel's lengthscale on each axis is its learned one times the model curve's ratio there
    (geometric mean 1), a Matern-5/2 of ``x / ratios``."""
    from scipy.stats import qmc

    from mixtune.surrogates import lengthscale_ratios, smooth_curve

    grid = BOX2[:, 0] + qmc.Sobol(2, seed=1).random(128) * (BOX2[:, 1] - BOX2[:, 0])

    def source(axis):
        u = (grid - BOX2[:, 0]) / (BOX2[:, 1] - BOX2[:, 0])
        curve = 1.0 + 0.5 * (u[:, 1 - axis] - 0.5) ** 2 + 0.3 * np.sin(12.0 * u[:, axis])
        q = grid[::16]
        return SourceData(BOX2, grid, curve, np.full(grid.shape[0], 1e-4), q, curve[::16] + 0.1,
                          np.full(q.shape[0], 1e-4))

    d = source(1)  # wiggles along the second gain
    r = lengthscale_ratios(d)
    ls = smooth_curve(d).lengthscales
    np.testing.assert_allclose(r, ls / np.sqrt(ls[0] * ls[1]), rtol=1e-12)
    assert np.prod(r) == pytest.approx(1.0) and r[0] > 2 * r[1]
    flipped = lengthscale_ratios(source(0))
    assert flipped[1] > 2 * flipped[0]
    assert lengthscale_ratios(data(model)) is None  # d = 1
    s = fit_surrogate("discrepancy", d)
    kern = s.model.covar_module
    ell = float(kern.base_kernel.lengthscale.detach())
    x = d.unit(d.q_theta)
    dist = np.sqrt((((x[:, None, :] - x[None, :, :]) / (ell * r)) ** 2).sum(-1))
    matern = (1 + np.sqrt(5) * dist + 5 * dist**2 / 3) * np.exp(-np.sqrt(5) * dist)
    import torch

    with torch.no_grad():
        k = kern(torch.as_tensor(x)).to_dense().numpy()
    np.testing.assert_allclose(k, float(kern.outputscale) * matern, rtol=1e-9)
