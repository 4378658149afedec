"""The model-based evidence of a set of identification records."""

import numpy as np
import pytest

from mixtune.asktell import Kind, Record
from mixtune.errors import MixtuneError
from mixtune.evidence import ModelEvidence
from mixtune.plants import make_plant
from mixtune.problem import TuningProblem
from mixtune.sysid import ARX

GRID = np.linspace(0.0, 0.5, 11)[:, None]


def _records(n=400, seed=0):
    rng = np.random.default_rng(seed)
    u = rng.standard_normal(n)
    return (Record(1, Kind.IDENTIFY, n, u, make_plant("prototype", random_state=rng).identify(u)),)


def _evidence(problem, records, seed=0):
    return ModelEvidence.identify(problem, records, GRID, np.random.default_rng(seed), np.random.default_rng(seed + 1))


def test_the_evidence_of_a_right_model_predicts_the_true_cost_and_is_reproducible():
    problem = TuningProblem(n_mc=200)
    records = _records()
    ev = _evidence(problem, records)
    true = make_plant("prototype").expected_return(problem.policy, GRID[:, 0], problem.spec)
    i = int(np.argmin(np.abs(GRID[:, 0] - 0.1)))
    assert abs(ev.curve.mean[i] / true[i] - 1) < 0.03  # J(0.1) = 8.247
    assert ev.misfit < 0.1 and ev.found_limits is None and ev.search is None
    # the same records and seed streams give the same evidence; other seeds other samples
    np.testing.assert_array_equal(ev.curve.returns, _evidence(problem, records).curve.returns)
    assert not np.array_equal(ev.curve.returns, _evidence(problem, records, seed=5).curve.returns)
    # later thetas are judged by the same sampled models
    np.testing.assert_allclose(ev.cost_at(GRID[3:5]).returns, ev.curve.returns[:, 3:5], rtol=1e-13)


def test_a_biased_model_misses_its_data():
    problem = TuningProblem(n_mc=50, estimator=ARX(na=2, nb=2, nk=1, kernel="tc"))
    assert _evidence(problem, _records(n=200)).misfit > 0.5


def test_the_safety_checks_judge_a_biased_model_s_samples_with_their_gain_off_by_the_misfit():
    """ARX(2,2) misses the prototype's data by m > 0.5 of the output's sd. Under proportional
    control a model whose input gain is ``g`` times its own is the same loop as the model at
    ``g theta`` (the stage cost is ``(r - y)^2``): the safety checks' returns at theta are each
    sampled model's worst return over theta (1 - m), theta and theta (1 + m)."""
    from mixtune.policies import Proportional

    problem = TuningProblem(n_mc=50, policy=Proportional(), estimator=ARX(na=2, nb=2, nk=1, kernel="tc"))
    ev = _evidence(problem, _records(n=200))
    m = ev.misfit
    assert 0.5 < m < 1.0
    theta = np.array([[0.05], [0.2], [0.4]])
    safety = ev.safety_cost_at(theta)
    scaled = [ev.cost_at(theta * g).returns for g in (1 - m, 1.0, 1 + m)]
    np.testing.assert_allclose(safety.returns, np.max(scaled, axis=0), rtol=1e-10)
    np.testing.assert_array_equal(safety.mean, ev.cost_at(theta).mean)  # the prediction is the model's own
    assert np.all(safety.unstable_fraction >= ev.cost_at(theta).unstable_fraction)
    # on the curve, computed once
    assert ev.safety_curve is ev.safety_curve
    np.testing.assert_allclose(ev.safety_curve.returns, ev.safety_cost_at(GRID).returns, rtol=1e-12)
    # a model that reproduces its data up to the noise is judged as it is
    right = _evidence(TuningProblem(n_mc=50), _records())
    right._misfit = 0.0
    assert right.safety_curve is right.curve


def test_the_open_loop_s_cost_is_known_from_the_noise_even_to_a_model_that_misses_its_data():
    """At theta = 0 the thesis's integrator never moves the input: the plant's output is its noise,
    and the expected return is ``J(0) = 10.10`` whatever the dynamics. ARX(1,1) misses the
    prototype's data and takes its error for noise, so its own curve puts J(0) well above that;
    the known cost reads the noise from the flexible reference fit and gets it within its sd. Where
    the input moves, the sampled models disagree and nothing is known."""
    problem = TuningProblem(n_mc=50)
    j0 = float(make_plant("prototype").expected_return(problem.policy, [0.0], problem.spec)[0])
    records = _records(n=200)
    for estimator, biased in ((None, False), (ARX(na=1, nb=1, nk=1, kernel="tc"), True)):
        ev = _evidence(problem if estimator is None else TuningProblem(n_mc=50, estimator=estimator), records)
        own = float(ev.curve.mean[0])
        assert (ev.misfit > 0.5 and own > 1.2 * j0) if biased else (ev.misfit < 0.1 and abs(own / j0 - 1) < 0.01)
        log_j, var = ev.known_cost([[0.0]])
        assert 0 < var < 1e-3
        assert abs(log_j - np.log(j0)) < 3 * np.sqrt(var)
        assert ev.known_cost([[0.1]]) is None
    # coloured noise: the open loop's cost counts the noise's stationary variance, not its innovation
    ev = _evidence(problem, _coloured_records(0.9, variance=0.1))
    log_j, var = ev.known_cost([[0.0]])
    j0 = 10.0 * (1.0 + 0.1)  # J(0) = 10 (r^2 + var y)
    assert abs(log_j - np.log(j0)) < 3 * np.sqrt(var) and np.sqrt(var) < 0.1


def _coloured_records(pole, n=400, seed=0, variance=0.01):
    """The prototype's identification record with AR(1) output noise of ``pole`` and stationary
    ``variance``."""
    from scipy.signal import lfilter

    rng = np.random.default_rng(seed)
    u = rng.standard_normal(n)
    w = np.sqrt(variance * (1 - pole**2)) * rng.standard_normal(n + 200)
    e = lfilter([1.0], [1.0, -pole], w)[200:]
    plant = make_plant("prototype")
    y = lfilter(plant.num, plant.den, u) + e
    return (Record(1, Kind.IDENTIFY, n, u, y),)


def test_a_query_s_run_to_run_variance_follows_the_colour_of_the_identification_residual():
    """With AR(1) output noise (pole 0.8), the noise the run variances are drawn with has the
    residual's lag-1 correlation and the model's noise variance, and a run's return scatters as
    the true plant's does under AR(1) noise of that variance (Monte Carlo of the true loop); with
    white noise the draws stay white."""
    from mixtune.checks import larger_noise
    from mixtune.closed_loop import simulate

    problem = TuningProblem(n_mc=20)
    theta = np.array([[0.1], [0.2]])
    for pole in (0.8, 0.0):
        ev = _evidence(problem, _coloured_records(pole))
        e = ev.residual_noise(np.random.default_rng(1), (2000, 50))
        rho = float(np.mean(e[:, 1:] * e[:, :-1]) / np.mean(e * e))
        assert abs(rho - pole) < 0.06
        assert abs(e.var() / larger_noise(ev.estimator) - 1) < 0.05
        # the true plant's return under the same kind of noise, run 4000 times
        rng = np.random.default_rng(2)
        from scipy.signal import lfilter

        w = np.sqrt(larger_noise(ev.estimator) * (1 - pole**2)) * rng.standard_normal((4000, 2, problem.spec.L + 200))
        noise = lfilter([1.0], [1.0, -pole], w, axis=-1)[..., 200:]
        plant = make_plant("prototype")
        tr = simulate(plant.num, plant.den, problem.policy, theta, problem.spec.L, problem.reference_signal(),
                      noise=noise)
        true_var = problem.spec.returns(problem.spec.stage_costs(tr.y, tr.u, tr.r)).var(axis=0)
        np.testing.assert_allclose(ev.run_variance(theta, np.random.default_rng(3)), true_var, rtol=0.25)


def test_a_model_that_misses_its_data_lends_its_run_to_run_variance_from_the_flexible_reference():
    """ARX(2,2) of the prototype takes its model error for noise: its own runs scatter hundreds of
    times more than the plant's. The flexible reference fitted to the same 200 samples gets the true
    loop's run-to-run variance of the return (Monte Carlo of the true plant, 4000 runs) within a
    factor of two, on every record tried."""
    from mixtune.checks import MAX_MISFIT
    from mixtune.closed_loop import simulate

    problem = TuningProblem(n_mc=20, estimator=ARX(na=2, nb=2, nk=1, kernel="tc"))
    theta = np.array([[0.05], [0.13]])
    plant = make_plant("prototype")
    noise = np.sqrt(plant.noise_variance) * np.random.default_rng(2).standard_normal((4000, 2, problem.spec.L))
    tr = simulate(plant.num, plant.den, problem.policy, theta, problem.spec.L, problem.reference_signal(), noise=noise)
    true_var = problem.spec.returns(problem.spec.stage_costs(tr.y, tr.u, tr.r)).var(axis=0)
    for seed in range(3):
        ev = _evidence(problem, _records(n=200, seed=seed))
        assert ev.misfit > MAX_MISFIT
        assert np.all(ev.run_variance(theta, np.random.default_rng(3)) > 100 * true_var)
        ratio = ev.run_variance(theta, np.random.default_rng(3), reference=True) / true_var
        assert np.all((ratio > 0.5) & (ratio < 2.0)), ratio
    assert ev.reference(1) is ev.reference(1) and ev.reference(0) is not ev.reference(1)


def test_a_model_that_misses_its_data_is_replaced_by_the_flexible_reference_that_reproduces_them():
    """ARX(2,2) misses the prototype's data by more than half the output's sd; with
    ``reference_model`` the evidence is, to the last digit, the one an ARX(10,10) TC with delay 1
    declared as the problem's model gives on the same records and streams (the same sampled
    models, the same curve), and it says what it replaced. A model that reproduces its data, or one
    whose data no linear model reproduces (the saturated prototype's, the actuator search off),
    is kept."""
    from mixtune.checks import MAX_MISFIT
    from mixtune.plants import PROTOTYPE_A, PROTOTYPE_B, HammersteinPlant, Saturation

    records = _records(n=200)
    biased = TuningProblem(n_mc=50, estimator=ARX(na=2, nb=2, nk=1, kernel="tc"))
    ev = ModelEvidence.identify(biased, records, GRID, np.random.default_rng(0), np.random.default_rng(1),
                                reference_model=True)
    direct = _evidence(TuningProblem(n_mc=50, estimator=ARX(na=10, nb=10, nk=1, kernel="tc")), records)
    assert ev.replaced > 0.5 and ev.misfit == direct.misfit < MAX_MISFIT
    np.testing.assert_array_equal(ev.samples.parameters, direct.samples.parameters)
    np.testing.assert_array_equal(ev.curve.returns, direct.curve.returns)
    assert ev.replacement_name() == "ARX(10,10) TC, delay 1"
    assert _evidence(biased, records).replaced is None  # without reference_model: kept
    right = TuningProblem(n_mc=50, estimator=ARX(na=10, nb=10, nk=3, kernel="tc"))  # the prototype's delay
    kept = ModelEvidence.identify(right, records, GRID, np.random.default_rng(0), np.random.default_rng(1),
                                  reference_model=True)
    assert kept.replaced is None and kept.estimator.get_params()["nk"] == 3
    rng = np.random.default_rng(3)
    u = 2.0 * rng.standard_normal(200)
    clipped = HammersteinPlant(PROTOTYPE_B, PROTOTYPE_A, Saturation(-0.3, 0.3), 0.01, rng)
    sat = (Record(1, Kind.IDENTIFY, 200, u, clipped.identify(u)),)
    linear = ModelEvidence.identify(biased, sat, GRID, np.random.default_rng(0), np.random.default_rng(1),
                                    reference_model=True)
    assert linear.misfit > MAX_MISFIT and linear.replaced is None and linear.estimator.get_params()["na"] == 2


def test_curves_kept_of_the_declared_model_are_not_taken_for_the_reference_in_its_place():
    """A study keeps each identification's curves (:meth:`ModelEvidence.kept_curves`) with which
    model they are of (:meth:`~ModelEvidence.kept_model`): a replaced model's evidence refuses the
    declared model's curves and computes its own, and takes its own."""
    records = _records(n=200)
    biased = TuningProblem(n_mc=50, estimator=ARX(na=2, nb=2, nk=1, kernel="tc"))

    def built(reference_model, curves=None):
        return ModelEvidence.identify(biased, records, GRID, np.random.default_rng(0), np.random.default_rng(1),
                                      reference_model=reference_model, curves=curves)

    declared, replaced = built(False), built(True)
    stale = {"model": declared.kept_model(), **declared.kept_curves()}
    assert not np.array_equal(stale["curve"].returns, replaced.curve.returns)
    np.testing.assert_array_equal(built(True, stale).curve.returns, replaced.curve.returns)
    own = {"model": replaced.kept_model(), **replaced.kept_curves()}
    assert built(True, own).curve is own["curve"]
    # curves kept without the marker are the declared model's
    assert built(True, declared.kept_curves()).curve is not declared.curve


def test_the_evidence_at_another_gain_is_the_sampled_models_with_their_input_gain_scaled():
    """Under proportional control a model whose input gain is ``g`` times its own is the same loop as
    the model at ``g theta`` (the stage cost is ``(r - y)^2``): the evidence at gain ``g`` gives, with
    the same noise draw, each sampled model's return at ``g theta``; its curve is on the same thetas."""
    from mixtune.policies import Proportional

    problem = TuningProblem(n_mc=50, policy=Proportional())
    ev = _evidence(problem, _records(n=200))
    g = 1.3
    scaled = ev.with_gain(g)
    theta = np.array([[0.05], [0.1], [0.2]])
    np.testing.assert_allclose(scaled.cost_at(theta).returns, ev.cost_at(theta * g).returns, rtol=1e-10)
    np.testing.assert_array_equal(scaled.curve.theta, ev.curve.theta)
    np.testing.assert_allclose(scaled.curve.returns, ev.cost_at(ev.curve.theta * g).returns, rtol=1e-10)
    assert scaled.misfit == ev.misfit and scaled.estimator is ev.estimator


def test_the_evidence_with_another_noise_runs_the_models_with_that_noise_variance():
    """``with_noise(s)``: the curve is the sampled models' cost with the identification's output
    noise variance times ``s`` (computed apart with :func:`model_based_cost`), the noise-free part
    unchanged; the open loop's known cost is the noise's share times ``s`` on top of the rest; a
    query's run variance shrinks with the noise; the misfit is counted beyond the smaller noise;
    scales compose and bad ones are refused."""
    from mixtune.estimate import model_based_cost

    problem = TuningProblem(n_mc=50)
    ev = _evidence(problem, _records(n=200))
    s = 0.25
    quiet = ev.with_noise(s)
    theta = np.array([[0.0], [0.1], [0.2]])
    expected = model_based_cost(ev.samples, problem.policy, theta, problem.spec, problem.reference_signal(),
                                noise=problem.mb_noise, noise_variance=ev.estimator.unbiased_output_noise_variance_ * s,
                                random_state=ev.noise_seed)
    np.testing.assert_allclose(quiet.cost_at(theta).returns, expected.returns, rtol=1e-12)
    assert np.all(quiet.cost_at(theta).mean < ev.cost_at(theta).mean)
    np.testing.assert_array_equal(quiet.curve.theta, ev.curve.theta)
    free = model_based_cost(ev.samples, problem.policy, theta[:1], problem.spec, problem.reference_signal(),
                            noise="none").returns[0, 0]
    (loud_log, _), (quiet_log, _) = ev.known_cost(theta[:1]), quiet.known_cost(theta[:1])
    assert np.exp(quiet_log) - free == pytest.approx(s * (np.exp(loud_log) - free), rel=1e-10)
    rv = [e.run_variance(theta[1:2], np.random.default_rng(3))[0] for e in (ev, quiet)]
    assert rv[1] < rv[0]
    assert ev.with_noise(0.5).with_noise(0.5).noise_scale == pytest.approx(0.25)
    # what the identification took for noise and the queries do not show is model error
    from mixtune.checks import misfit_of

    floor = ev.noise_floor(ev.reference(ev.estimator.nk))
    assert quiet.misfit == pytest.approx(misfit_of(ev.estimator, ev.records, noise_variance=s * floor), rel=1e-12)
    assert quiet.misfit > ev.misfit and ev.with_gain(1.2).misfit == ev.misfit
    assert quiet.estimator is ev.estimator and ev.noise_scale == 1.0
    with pytest.raises(MixtuneError, match="scale=0.0 must be a positive number"):
        ev.with_noise(0.0)


def test_the_noise_correlation_is_the_residual_s_and_the_coloured_floor_takes_its_variance():
    """AR(1) output noise with pole 0.8 (variance 0.04) on the prototype, 400 samples: the
    residual's AR polynomial finds the pole, the correlation is ``0.8^|i - j|``, and the misfit's
    floor with ``coloured_noise`` is the noise's variance, colour included, which the innovation
    variance (the white floor) is about ``1 - 0.8^2`` of; with white noise the correlation is the
    identity and both floors agree."""
    problem = TuningProblem(n_mc=20)
    records = _coloured_records(0.8, n=400, variance=0.04)
    white_ev = _evidence(problem, records)
    ev = ModelEvidence.identify(problem, records, GRID, np.random.default_rng(0), np.random.default_rng(1),
                                coloured_noise=True)
    den = ev.residual_ar(ev.reference(0))
    assert den.size >= 2 and abs(-den[1] - 0.8) < 0.1
    R = ev.noise_correlation(5, ev.reference(0))
    np.testing.assert_allclose(R[0], 0.8 ** np.arange(5), atol=0.08)
    np.testing.assert_allclose(R, R.T) and np.testing.assert_allclose(np.diag(R), 1.0)
    ref = ev.reference(1)
    assert abs(ev.noise_floor(ref) / 0.04 - 1) < 0.25
    assert white_ev.noise_floor(ref) < 0.6 * ev.noise_floor(ref)
    assert ev.misfit <= white_ev.misfit
    white_records = _coloured_records(0.0, n=400, variance=0.04)
    white = ModelEvidence.identify(problem, white_records, GRID, np.random.default_rng(0), np.random.default_rng(1),
                                   coloured_noise=True)
    np.testing.assert_allclose(white.noise_correlation(4, white.reference(0)), np.eye(4), atol=0.1)
    ref = white.reference(1)
    assert 1.0 <= white.noise_floor(ref) / _evidence(problem, white_records).noise_floor(ref) < 1.1


def test_a_wrong_delay_is_not_passed_off_as_coloured_noise():
    """A delay two samples too long (the prototype's is 3) misses its data whether or not the floor counts the colour:
    the coloured floor is the residual of the reference with no delay, not of one with the
    model's delay."""
    problem = TuningProblem(n_mc=20, estimator=ARX(na=10, nb=10, nk=5, kernel="tc"))
    records = _coloured_records(0.0, n=200, variance=0.01)
    ev = ModelEvidence.identify(problem, records, GRID, np.random.default_rng(0), np.random.default_rng(1),
                                coloured_noise=True)
    assert ev.misfit > 0.2 and _evidence(problem, records).misfit > 0.2


def test_a_wrong_structure_the_reference_reproduces_is_replaced_without_a_search_for_limits():
    """A delay two samples too long on the linear prototype misses its data, as a model behind
    undeclared actuator limits would; the flexible reference reproduces the records, so the model
    is replaced and no limits are looked for (a search behind the wrong model could fit its error
    with limits the plant does not have). Without the replacement the search runs."""
    problem = TuningProblem(n_mc=20, estimator=ARX(na=10, nb=10, nk=5, kernel="tc"))
    records = _records(n=100)
    kw = dict(find_limits=True)
    ev = ModelEvidence.identify(problem, records, GRID, np.random.default_rng(0), np.random.default_rng(1),
                                reference_model=True, **kw)
    assert ev.replaced is not None and ev.replaced > 0.2 and ev.search is None and ev.found_limits is None
    declared = ModelEvidence.identify(problem, records, GRID, np.random.default_rng(0), np.random.default_rng(1), **kw)
    assert declared.search is not None


def test_a_residual_that_follows_the_input_is_not_taken_for_coloured_noise():
    """Residual analysis tells noise from model error: on a plant with a delay of 15 samples,
    which ARX(10, 10) cannot reach, the flexible reference's residual is coloured (the plant's pole
    0.8) but follows the input 15 samples back, so it is model error, and the misfit's floor stays
    the innovation variance; AR(1) output noise on the prototype is independent of the input and
    taken as coloured."""
    from mixtune.plants import LTIPlant

    rng = np.random.default_rng(3)
    u = rng.standard_normal(200)
    y = LTIPlant(np.r_[np.zeros(15), 0.2], [1.0, -0.8], 0.01, rng).identify(u)
    problem = TuningProblem(n_mc=20)
    ev = ModelEvidence.identify(problem, (Record(1, Kind.IDENTIFY, 200, u, y),), GRID, np.random.default_rng(0),
                                np.random.default_rng(1), coloured_noise=True)
    assert ev.residual_ar(ev.reference(0)).size > 1  # coloured
    assert not ev.noise_coloured()
    assert ev.noise_floor(ev.reference(1)) == ev.reference(1).noise_variance_
    noisy = ModelEvidence.identify(problem, _coloured_records(0.8, n=400, variance=0.04), GRID, np.random.default_rng(0),
                                   np.random.default_rng(1), coloured_noise=True)
    assert noisy.noise_coloured()
    white_flag = ModelEvidence.identify(problem, _coloured_records(0.8, n=400, variance=0.04), GRID,
                                        np.random.default_rng(0), np.random.default_rng(1))
    assert not white_flag.noise_coloured()  # only with coloured_noise


def test_a_white_residual_is_seldom_taken_for_coloured_noise():
    """On 40 identifications of 50 samples of the prototype with white noise, AIC gives the
    flexible reference's residual an autoregressive order above 0 in about half (20); the
    whiteness test keeps most of those white (7 are left: an in-sample residual of 50 samples
    and 21 parameters is not quite white)."""
    problem = TuningProblem(n_mc=20)
    ar, coloured = 0, 0
    for seed in range(40):
        ev = ModelEvidence.identify(problem, _records(n=50, seed=seed), GRID, np.random.default_rng(0),
                                    np.random.default_rng(1), coloured_noise=True)
        ar += ev.residual_ar(ev.reference(0)).size > 1
        coloured += ev.noise_coloured()
    assert coloured <= ar // 2 and coloured <= 10, (coloured, ar)


def test_an_actuator_search_kept_by_a_study_is_taken_without_searching_again(monkeypatch):
    """Behind a cubic the residual test sends the model to the search, which finds the cubic
    (:func:`~mixtune.sysid.find_input_nonlinearity`); a study keeps its result with the curves
    (:meth:`ModelEvidence.kept_model`), and another process builds the same evidence from it
    without searching: the same actuator, model and curve. A linear plant's residual passes the
    test and no search runs. Damaged arrays are searched again."""
    import mixtune.sysid
    from mixtune import evidence
    from mixtune.plants import PROTOTYPE_A, PROTOTYPE_B, Cubic, HammersteinPlant

    problem = TuningProblem(n_mc=50)
    rng = np.random.default_rng(4)
    u = rng.standard_normal(150)
    cubic = (Record(1, Kind.IDENTIFY, 150, u, HammersteinPlant(PROTOTYPE_B, PROTOTYPE_A, Cubic(0.5), 0.01,
                                                               rng).identify(u)),)

    def built(records, curves=None):
        return ModelEvidence.identify(problem, records, GRID, np.random.default_rng(0), np.random.default_rng(1),
                                      find_limits=True, curves=curves)

    searched = built(cubic)
    assert isinstance(searched.actuator, Cubic) and searched.search.log_evidence_gain > 20
    assert built(cubic).actuator == searched.actuator  # the process's own copy of the search
    evidence._SEARCHES.clear()  # a new process
    real = mixtune.sysid.find_input_nonlinearity
    monkeypatch.setattr(mixtune.sysid, "find_input_nonlinearity", lambda *a, **k: pytest.fail("searched"))
    linear = built(_records(n=150))
    assert linear.actuator is None and linear.search is None and "search" not in linear.kept_model()
    again = built(cubic, {"model": searched.kept_model()})
    assert again.actuator == searched.actuator and again.search.log_evidence_gain == searched.search.log_evidence_gain
    np.testing.assert_array_equal(again.estimator.parameters_, searched.estimator.parameters_)
    np.testing.assert_array_equal(again.curve.returns, searched.curve.returns)
    monkeypatch.setattr(mixtune.sysid, "find_input_nonlinearity", real)
    damaged = {"model": {"search": np.array([1.0, 7.0, 0.5, np.nan])}}
    assert built(cubic, damaged).actuator == searched.actuator
