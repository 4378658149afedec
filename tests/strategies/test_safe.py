"""The safe sequential strategy (``auto``): safety, the adaptive split, the model checks, theta*."""

from dataclasses import replace

import numpy as np
import pytest

from mixtune.acquisition import Safety, check_points
from mixtune.asktell import Record
from mixtune.errors import MixtuneError
from mixtune.plants import make_plant
from mixtune.problem import TuningProblem
from mixtune.strategies import SafeOptions, SafeSequential, default_n_mb

GRID = np.linspace(0.0, 0.5, 101)[:, None]


def _run_safe(seed, problem, safety, split="fixed", plant=None, guard="shape", check="trajectory", **options):
    """Drive SafeSequential on the prototype; yield (history, state) before every query and at the end."""
    strategy = SafeSequential(problem, options=SafeOptions(split=split, guard=guard, check=check, **options),
                              safety=safety, seed=seed)
    plant = make_plant("prototype", random_state=seed) if plant is None else plant
    history, step = [], 0
    while True:
        exp = strategy.propose(tuple(history), step, problem.n_total - sum(r.n_samples for r in history))
        if history:
            yield tuple(history), strategy.state(tuple(history)), exp
        if exp is None:
            return
        if exp.kind == "identify":
            rec = Record(step + 1, "identify", exp.n_samples, exp.u, plant.identify(exp.u))
        else:
            tr = plant.run(problem.policy, exp.theta, exp.n_samples, exp.reference)
            rec = Record(step + 1, "query", exp.n_samples, tr.u, tr.y, exp.theta, exp.reference)
        history.append(rec)
        step += 1


def test_on_the_prototype_the_safe_set_is_safe_and_holds_the_optimum_once_confirmed():
    problem = TuningProblem(n_mc=200)
    true = make_plant("prototype")
    limit = 2 * float(true.expected_return(problem.policy, [0.0], problem.spec)[0])
    safety = Safety(safe_theta=(0.0,), limit=limit)
    theta_opt = 0.1307
    j_grid = true.expected_return(problem.policy, GRID[:, 0], problem.spec)
    for seed in range(3):
        for history, state, exp in _run_safe(seed, problem, safety):
            safe = state.safe
            assert np.all(j_grid[safe.mask] < limit), "a theta whose true cost exceeds the limit is in the safe set"
            if exp is not None and exp.kind == "query":
                assert safe.mask[np.argmin(np.abs(GRID[:, 0] - exp.theta[0]))]
        assert sum(r.kind == "query" for r in history) == 3
        assert safe.mask[np.argmin(np.abs(GRID[:, 0] - theta_opt))]
        rec = SafeSequential(problem, options=SafeOptions(split="fixed"), safety=safety, seed=seed).recommend(history)
        assert abs(rec.theta_star[0] - theta_opt) < 0.011 and rec.band[0] <= rec.predicted_cost <= rec.band[1]


def test_with_a_biased_model_the_shape_guard_stays_safe_and_its_queries_reach_the_optimum():
    """ARX(2,2) puts the prototype's cost ~4x too high: a level the mean's constant learns. The
    shape guard's safe set never holds a theta whose true cost exceeds the limit, and from the
    open loop's known cost its three queries climb to the optimum (0.131). The 'total' guard,
    whose amplitude counts the level too, learns a longer lengthscale from the same queries: in
    one of these runs its safe set held, and its third query asked, a theta over the limit; the
    flexible reference of the identification record (``reference_veto``, the default) sees that
    theta ruinous and keeps it out of even the 'total' guard's set. The declared model is kept
    (``reference_model=False``): these are the defences for a model the reference cannot replace."""
    from mixtune.sysid import ARX

    problem = TuningProblem(n_mc=200, estimator=ARX(na=2, nb=2, nk=1, kernel="tc"))
    true = make_plant("prototype")
    limit = 2 * float(true.expected_return(problem.policy, [0.0], problem.spec)[0])
    safety = Safety(safe_theta=(0.0,), limit=limit)
    j_grid = true.expected_return(problem.policy, GRID[:, 0], problem.spec)
    unsafe = {}
    for guard, veto in (("shape", True), ("total", False), ("total", True)):
        for seed in range(3, 6):
            key = (guard, veto, seed)
            for history, state, exp in _run_safe(seed, problem, safety, guard=guard, reference_veto=veto,
                                                     reference_model=False):
                unsafe[key] = unsafe.get(key, False) or bool(np.any(j_grid[state.safe.mask] >= limit))
            queries = np.array([r.theta[0] for r in history if r.kind == "query"])
            assert state.safe.guard.name == ("guard" if guard == "shape" else "discrepancy")
            if guard == "shape":
                assert not unsafe[key], "an unsafe theta is in the safe set"
                assert np.all(queries > 0.0) and queries.max() >= 0.12
    assert any(unsafe["total", False, seed] for seed in range(3, 6))
    assert not any(unsafe["total", True, seed] for seed in range(3, 6))


def test_the_adaptive_split_identifies_more_only_when_the_model_is_confirmed():
    """A right model (ARX(10,10)) reproduces its data and agrees with the first query: the rest
    of the budget identifies. ARX(2,2) misses the prototype's resonance: kept as declared
    (``reference_model=False``) it is rejected and all of the budget is queried; by default the
    flexible reference that reproduces the data replaces it, and the split is the right model's."""
    from mixtune.sysid import ARX

    safety = Safety(safe_theta=(0.0,), limit=20.2)
    right = TuningProblem(n_mc=200)
    *_, (history, state, _) = list(_run_safe(1, right, safety, split="adaptive"))
    assert [r.kind for r in history] == ["identify", "query", "identify"] and sum(r.n_samples for r in history) == 200
    assert state.source.misfit < 0.2
    biased = TuningProblem(n_mc=200, estimator=ARX(na=2, nb=2, nk=1, kernel="tc"))
    *_, (history, state, _) = list(_run_safe(1, biased, safety, split="adaptive", reference_model=False))
    assert [r.kind for r in history] == ["identify", "query", "query", "query"] and state.source.misfit > 0.5
    strategy = SafeSequential(biased, options=SafeOptions(split="adaptive"), safety=safety, seed=1)
    *_, (history, state, _) = list(_run_safe(1, biased, safety, split="adaptive"))
    assert [r.kind for r in history] == ["identify", "query", "identify"] and state.source.misfit < 0.2
    ev = strategy.model_evidence(history[:1])
    assert ev.replaced > 0.5 and ev.estimator.get_params()["na"] == 10 and ev.misfit < 0.2
    with pytest.raises(MixtuneError, match="split='sometimes' must be one of 'adaptive', 'fixed'"):
        SafeOptions(split="sometimes")


def test_a_query_at_the_open_loop_confirms_the_model_only_when_confirm_is_queries():
    """A cost limit 5 % over the open loop's leaves only the safe seed (theta = 0, no input reaches
    the plant) in the safe set, and the first query goes there. Every sampled model predicts its
    cost alike, so it cannot contradict the model: with ``confirm='queries'`` it still confirms it
    and the rest of the budget identifies; with ``confirm='tested'`` the rest goes to queries."""
    problem = TuningProblem(n_mc=200)
    j0 = float(make_plant("prototype").expected_return(problem.policy, [0.0], problem.spec)[0])
    safety = Safety(safe_theta=(0.0,), limit=1.05 * j0)
    kinds = {}
    for confirm in ("queries", "tested"):
        strategy = SafeSequential(problem, options=SafeOptions(confirm=confirm), safety=safety, seed=1)
        history, step = [], 0
        plant = make_plant("prototype", random_state=1)
        while (exp := strategy.propose(tuple(history), step, problem.n_total - sum(r.n_samples for r in history))):
            if exp.kind == "identify":
                history.append(Record(step + 1, "identify", exp.n_samples, exp.u, plant.identify(exp.u)))
            else:
                assert exp.theta[0] == 0.0
                tr = plant.run(problem.policy, exp.theta, exp.n_samples, exp.reference)
                history.append(Record(step + 1, "query", exp.n_samples, tr.u, tr.y, exp.theta, exp.reference))
            step += 1
        kinds[confirm] = [r.kind for r in history]
        assert not strategy._tested(tuple(history))
    assert kinds == {"queries": ["identify", "query", "identify"], "tested": ["identify", "query", "query", "query"]}
    with pytest.raises(MixtuneError, match="confirm='always' must be one of 'queries', 'tested'"):
        SafeOptions(confirm="always")


def test_the_simulation_check_sees_a_drifted_gain_that_one_query_s_cost_does_not():
    """After identification the plant's gain grows by 30 %: at the model's optimum that moves the
    cost by 7 %, a few times one query's noise, and in the first run the cost check confirms the
    stale model (in the second it sees the drift too). In both runs the queries' outputs
    contradict it (check='trajectory'): the rest of the budget is queried and theta* comes from a
    surrogate that learns the model's error, never from 'data'. A model once rejected stays
    rejected, though a later check may pass. Without the gain correction, whose queries go where
    the drifted plant's optimum is, not where the stale model's is, and with the noise taken for
    white: on the second seed the 50-sample identification's residual passes for coloured (its
    lag-2 correlation -0.3), and the output check alone, judging by that colour, does not reject
    (p = 0.12) where the gain and cost checks do."""
    from mixtune.plants import PROTOTYPE_A, PROTOTYPE_B, DriftingPlant

    safety = Safety(safe_theta=(0.0,), limit=20.2)
    for seed in (0, 5):
        kinds = {}
        for check in ("cost", "trajectory"):
            plant = DriftingPlant(PROTOTYPE_B, PROTOTYPE_A, 1.3, 0.01, seed)
            *_, (history, state, _) = list(_run_safe(seed, TuningProblem(n_mc=200), safety, split="adaptive", plant=plant,
                                                      check=check, gain_correction=False, coloured_noise=False))
            kinds[check] = [r.kind for r in history]
            if check == "trajectory":
                strategy = SafeSequential(TuningProblem(n_mc=200), options=SafeOptions(check=check, gain_correction=False, coloured_noise=False),
                                          safety=safety, seed=seed)
                c = strategy.model_checks(history)
                assert c.gain_p < 1e-6 and c.p < 0.05 and c.rejected
                assert state.surrogate.name != "data"
                assert 0.15 < c.gain < 0.45  # the gain check measures the 30 % drift
                # the in-sample residual as the noise variance makes the check sharper still
                sharp = SafeSequential(TuningProblem(n_mc=200),
                                       options=SafeOptions(check=check, check_noise="residual", gain_correction=False,
                                                           coloured_noise=False),
                                       safety=safety, seed=seed)
                assert sharp.model_checks(history).simulation_p <= c.simulation_p
        queried = ["identify", "query", "query", "query"]
        assert kinds == {"cost": ["identify", "query", "identify"] if seed == 0 else queried, "trajectory": queried}
    # here the cost check rejects the model at the first query only (with each query's variance
    # floored (5.36), wide enough for the later checks to pass); it stays rejected
    plant = DriftingPlant(PROTOTYPE_B, PROTOTYPE_A, 1.3, 0.01, 7)
    *_, (history, _, _) = list(_run_safe(7, TuningProblem(n_mc=200), safety, split="adaptive", plant=plant, check="cost",
                                         query_variance="model", gain_correction=False, coloured_noise=False))
    strategy = SafeSequential(TuningProblem(n_mc=200), options=SafeOptions(check="cost", query_variance="model",
                                                                           gain_correction=False, coloured_noise=False),
                              safety=safety, seed=7)
    assert [r.kind for r in history] == ["identify", "query", "query", "query"]
    assert [strategy._rejected_at(history[:e]) is not None for e in (2, 3, 4)] == [True, False, False]
    # the weight its veto keeps is the Bayes-factor bound of the p-value that rejected it
    assert strategy.veto_weight(history) == pytest.approx(strategy.model_checks(history[:2]).veto_weight)
    assert strategy._model_rejected(history)
    with pytest.raises(MixtuneError, match="check='outputs' must be one of 'trajectory', 'cost'"):
        SafeOptions(check="outputs")
    with pytest.raises(MixtuneError, match="check_noise='innovation' must be one of 'larger', 'residual'"):
        SafeOptions(check_noise="innovation")


def test_the_model_check_alone_would_refuse_what_the_sampled_models_call_ruinous():
    problem = TuningProblem(n_mc=200)
    safety = Safety(safe_theta=(0.0,), limit=20.2, beta=float("inf"))  # no plant check: the models decide
    history, state, exp = next(_run_safe(0, problem, safety))
    safe = state.safe
    assert exp.kind == "query"
    assert np.all(safe.exceed_fraction[safe.mask] <= 0.05) and not safe.mask[GRID[:, 0] >= 0.3].any()
    # theta = 0.13, the optimum, is asymptotically unstable for every sampled model, yet safe
    i = np.argmin(np.abs(GRID[:, 0] - 0.13))
    assert safe.unstable_fraction[i] > 0.95 and safe.mask[i]


def test_auto_splits_the_budget_and_validates_its_options():
    s = SafeSequential(TuningProblem())
    assert (s.n_mb, s.n_queries, s.options.acquisition, s.name) == (50, 3, "lcb", "auto")
    assert default_n_mb(80, 50) == 80  # not two queries: the model alone
    with pytest.raises(MixtuneError, match="unknown acquisition"):
        SafeOptions(acquisition="ei")
    with pytest.raises(MixtuneError, match="unknown surrogate"):
        SafeOptions(surrogates=("kriging",))
    with pytest.raises(MixtuneError, match="must be a point of Theta"):
        SafeSequential(TuningProblem(), safety=Safety(safe_theta=(1.0,)))
    with pytest.raises(MixtuneError, match="between 0 and the budget"):
        SafeSequential(replace(TuningProblem(), n_total=100), n_mb=150)
    with pytest.raises(MixtuneError, match="guard='level' must be one of 'shape', 'total'"):
        SafeOptions(guard="level")
    with pytest.raises(MixtuneError, match="check_level=1.5 must lie in"):
        SafeOptions(check_level=1.5)


def test_auto_runs_a_two_parameter_pi_study_with_the_model_prior_surrogates():
    from mixtune.policies import PI
    from mixtune.study import Study

    box = np.array([[-0.2, 0.2], [0.0, 0.2]])
    problem = TuningProblem(policy=PI(), bounds=box, grid=np.array([[0.0, 0.0], [0.05, 0.02]]), n_mc=200)
    strategy = SafeSequential(problem, options=SafeOptions(split="fixed"), safety=Safety(limit=20.2, safe_theta=(0.0, 0.0)),
                              seed=0)
    assert strategy.options.surrogates == ("data", "discrepancy", "cokriging") and strategy.mb_grid.shape == (128, 2)
    with Study.simulated(strategy) as study:
        rec = study.optimize(make_plant("prototype", random_state=0), progress=False)
        history = study.history()
    queries = np.array([r.theta for r in history if r.kind == "query"])
    assert queries.shape == (3, 2) and len({tuple(q) for q in queries.round(6)}) == 3  # three distinct queries
    true = make_plant("prototype").expected_return(PI(), queries, problem.spec)
    assert np.all(true < 20.2) and rec.band[0] <= rec.predicted_cost <= rec.band[1]
    # theta* and the queries are refined off the 128 Sobol candidates, and theta* is checked for safety there
    mb = strategy.model_evidence(history).curve
    assert mb.theta.shape == (128 + 2 * 32, 2)  # the Sobol design and two local rounds around the optimum
    assert np.min(np.linalg.norm(mb.theta - rec.theta_star, axis=1)) > 1e-6
    ok, exceed, _ = check_points(rec.theta_star, rec.surrogate, strategy.safety, 20.2,
                                 strategy.model_returns(history, rec.theta_star[None, :]))
    assert ok[0] and exceed[0] <= 0.05
    j_opt = 1.129  # tests/test_controllers.py: the true optimum of this box
    assert make_plant("prototype").expected_return(PI(), rec.theta_star[None, :], problem.spec)[0] < 1.1 * j_opt  # J(0) = 10.1


def test_auto_without_identification_queries_a_two_parameter_box():
    from mixtune.policies import PI
    from mixtune.study import Study

    problem = TuningProblem(policy=PI(), bounds=((0.0, 0.1), (0.0, 0.05)), grid=np.array([[0.0, 0.0]]), n_mc=50)
    strategy = SafeSequential(problem, n_mb=0, safety=Safety(limit=20.2), seed=0)
    with Study.simulated(strategy) as study:
        rec = study.optimize(make_plant("prototype", random_state=0), progress=False)
        queries = np.array([r.theta for r in study.history() if r.kind == "query"])
    assert queries.shape == (4, 2) and np.all(queries[0] == 0.0)  # starts at the safe corner
    assert rec.theta_star.shape == (2,) and np.all((queries >= 0) & (queries <= [0.1, 0.05]))


def test_a_query_s_variance_is_the_plant_s_run_to_run_spread():
    """(5.36) reads the scatter of one run's windows. At theta = 0.13 they share the run's noise
    and it gives about a third of the variance of the return from one run to the next; at 0.3 the
    loop rings and the transient's scatter makes it about eight times too large. The default
    (query_variance='run') is the spread of noisy runs of the identified model, which matches the
    plant's own spread at both; 'model' floors (5.36) by it and 'own' keeps (5.36). A model that
    misses its own data (ARX(2,2)), whose residual is model error, not noise, gets the spread of
    the flexible reference fitted to the same record."""
    from mixtune.estimate import model_free_estimate
    from mixtune.plants import PROTOTYPE_A, PROTOTYPE_B, LTIPlant
    from mixtune.sysid import ARX

    problem = TuningProblem(n_mc=50)
    rng = np.random.default_rng(4)
    plant = LTIPlant(PROTOTYPE_B, PROTOTYPE_A, 0.01, rng)
    u = rng.standard_normal(1000)
    history = [Record(1, "identify", 1000, u, plant.identify(u))]
    var_log, ratio = [], []
    for i, th in enumerate((0.13, 0.3)):
        theta = np.array([[th]])
        runs = [plant.run(problem.policy, theta, 50) for _ in range(600)]
        ests = [model_free_estimate(problem.spec.stage_costs(r.y, r.u, r.r), problem.spec, theta[0]) for r in runs]
        spread = np.var([e.mean for e in ests], ddof=1)
        ratio.append(np.median([e.var_mean for e in ests]) / spread)
        var_log.append(spread / ests[0].mean**2)
        history.append(Record(2 + i, "query", 50, runs[0].u, runs[0].y, theta[0], runs[0].r))
    assert ratio[0] < 0.5 and ratio[1] > 4.0  # (5.36) misses the spread at 0.13, overstates it at 0.3
    run = SafeSequential(problem, seed=0).state(history).source  # the default
    floor = SafeSequential(problem, options=SafeOptions(query_variance="model"), seed=0).state(history).source
    own = SafeSequential(problem, options=SafeOptions(query_variance="own"), seed=0).state(history).source
    # on the safe side: the noise is the larger of the model's two noise estimates, and an ARX
    # model's innovation variance exceeds this output-error plant's noise
    assert np.all((0.8 * np.array(var_log) < run.q_var) & (run.q_var < 1.8 * np.array(var_log)))
    np.testing.assert_allclose(floor.q_var, np.maximum(run.q_var, own.q_var), rtol=1e-12)
    assert own.q_var[0] < 0.6 * run.q_var[0] and own.q_var[1] > 3.0 * run.q_var[1]
    biased = replace(problem, estimator=ARX(na=2, nb=2, nk=1, kernel="tc"))
    kept = SafeOptions(reference_model=False)  # the declared model, not the reference in its place
    a = SafeSequential(biased, options=kept, seed=0).state(history).source
    b = SafeSequential(biased, options=replace(kept, query_variance="own"), seed=0).state(history).source
    assert a.misfit > 0.2
    # the flexible reference's runs: here it is the default model itself, fitted to the same record
    np.testing.assert_allclose(a.q_var, run.q_var, rtol=1e-12)
    assert own.q_var[0] < 0.6 * a.q_var[0] and b.q_var[0] < 0.6 * a.q_var[0]
    with pytest.raises(MixtuneError, match="query_variance='simulated' must be one of 'run', 'model', 'own'"):
        SafeOptions(query_variance="simulated")


def test_theta_star_is_refined_between_the_candidates():
    """On an 11-point candidate grid (spacing 0.05) the optimum 0.1307 lies between 0.10 and
    0.15; theta* is the surrogate's minimiser between the neighbours, not the best grid point."""
    from mixtune.study import Study

    problem = TuningProblem(n_mc=200)
    safety = Safety(safe_theta=(0.0,), limit=20.2)
    # seed 1: the query agrees with the model and the rest is identified (at seed 0 the checks
    # raise one of their 5 % false alarms, and three queries leave theta* on a queried grid point)
    strategy = SafeSequential(problem, options=SafeOptions(n_candidates=11), safety=safety, seed=1)
    with Study.simulated(strategy) as study:
        rec = study.optimize(make_plant("prototype", random_state=1), progress=False)
        assert [r.kind for r in study.history()] == ["identify", "query", "identify"]
    assert abs(rec.theta_star[0] - 0.1307) < 0.005
    assert min(abs(rec.theta_star[0] - g) for g in np.linspace(0, 0.5, 11)) > 1e-3


def test_the_cost_limit_is_the_model_s_cost_at_the_safe_theta_itself():
    """PI in 2-D: no Sobol candidate is the safe theta (0, 0); the limit is limit_factor x the sampled
    models' cost there, the open loop's 10.1 (every model gives it: u = 0), not at the nearest candidate."""
    from mixtune.policies import PI

    problem = TuningProblem(policy=PI(), bounds=((-0.2, 0.2), (0.0, 0.2)), grid=[[0.0, 0.0]], n_mc=50)
    strategy = SafeSequential(problem, safety=Safety(safe_theta=(0.0, 0.0), limit_factor=2.0), seed=0)
    plant = make_plant("prototype", random_state=0)
    e = strategy.propose((), 0, 200)
    history = (Record(1, "identify", e.n_samples, e.u, plant.identify(e.u)),)
    state = strategy.state(history)
    assert not np.any(np.all(state.safe.theta == 0.0, axis=1))
    j0 = make_plant("prototype").expected_return(PI(), np.zeros((1, 2)), problem.spec)[0]  # 10.10
    assert abs(state.safe.limit / (2 * j0) - 1) < 0.05


def test_a_rejected_model_s_safe_set_grows_from_the_plant_to_the_optimum():
    """A resonant plant (optimum 0.461, J <= 10.1 over the whole box) identified as ARX(1,1): the
    queries reject the model. With its whole veto the safe set creeps up from the safe seed and
    stops short of the optimum after four queries; with the veto weighed by the evidence against
    it, the plant GP's own safe set carries it to the optimum in the same four queries. The
    declared model is kept (``reference_model=False``), as where no flexible model fits the data."""
    from mixtune.plants import LTIPlant
    from mixtune.policies import ThesisIntegrator
    from mixtune.study import Study
    from mixtune.sysid import ARX

    num, den = [0, 0, 0.12, 0.10], [1, -1.5, 0.7]
    problem = TuningProblem(n_total=250, bounds=(0.0, 0.5), n_mc=200, estimator=ARX(na=1, nb=1, nk=1, kernel="tc"))
    exact = LTIPlant(num, den, 0.01).expected_return
    reached = {}
    for trust, acq in (("checks", "lcb"), ("weighed", "lcb"), ("weighed", "kg")):
        strategy = SafeSequential(problem, n_mb=50, options=SafeOptions(trust=trust, split="fixed", acquisition=acq,
                                                                          reference_model=False),
                                  safety=Safety(safe_theta=(0.0,)), seed=0)
        with Study.simulated(strategy) as study:
            rec = study.optimize(LTIPlant(num, den, 0.01, 0), progress=False)
            history = study.history()
        queries = np.array([r.theta[0] for r in history if r.kind == "query"])
        assert len(queries) == 4 and np.all(queries > 0.0)  # none at the seed, whose cost is known
        assert np.all(exact(ThesisIntegrator(), queries, problem.spec) < rec.cost_limit)
        assert strategy.veto_weight(history) is not None  # rejected either way
        assert rec.surrogate_name != "data"  # a rejected model never gives the model's own band
        reached[trust, acq] = (rec.safe_set.interval()[1], queries.max(), len(set(queries)))
    assert reached["checks", "lcb"][0] < 0.461 and reached["checks", "lcb"][1] < 0.4
    assert reached["weighed", "lcb"][0] >= 0.461 and reached["weighed", "lcb"][1] >= 0.4
    # with the knowledge gradient the set grows as far, and its four queries are four different thetas
    assert reached["weighed", "kg"][0] >= 0.461 and reached["weighed", "kg"][2] == 4



def test_the_first_query_is_where_the_sampled_models_at_their_worst_gain_cost_least_on_average():
    """Pair 37 of the random suite's tuning seeds: a plant of order 3-6 identified as ARX(2,2),
    which misses its data by half the output's sd. The GP through the model-based costs puts the
    optimum next to the model's stability margin, where the plant's cost is over the limit; the
    first query goes instead to the safe candidate of the smallest mean return over the sampled
    models, each at its worst over the gain error the misfit allows, and is below the limit. The
    declared model is kept (``reference_model=False``), as where no flexible model fits the data."""
    from mixtune.experiments.suite import SuiteConfig, _strategy, framed_pair, pair_tasks, true_cost
    from mixtune.experiments.sweep import run_streams

    fp = framed_pair(*pair_tasks(SuiteConfig(pairs=38, seed=0, n_mc=500))[37])
    assert fp.pair.family == "under" and (fp.pair.na, fp.pair.nb) == (2, 2)
    plant_ss, strategy_ss = run_streams(fp.streams, "auto")
    limit = fp.framed["limit"]
    strategy = _strategy("auto", fp.problem, limit, strategy_ss, {"reference_model": False})
    plant = fp.pair.plant(np.random.default_rng(plant_ss))
    exp = strategy.propose((), 0, fp.problem.n_total)
    history = (Record(1, "identify", exp.n_samples, exp.u, plant.identify(exp.u)),)
    query = strategy.propose(history, 1, fp.problem.n_total - exp.n_samples)
    ev, state = strategy.model_evidence(history), strategy.state(history)
    assert 0.3 < ev.misfit < 1.0
    mean = ev.safety_curve.returns.mean(axis=0)
    np.testing.assert_array_equal(query.theta, state.safe.theta[np.argmin(np.where(state.safe.mask, mean, np.inf))])
    on_margin = strategy._theta_star(history, state)
    assert true_cost(fp.pair, fp.framed, on_margin)[0] > limit > true_cost(fp.pair, fp.framed, query.theta)[0]


def test_no_query_is_spent_at_a_seed_whose_cost_is_known():
    """Pair 25 of the random suite's tuning seeds: a plant of order 3-6 identified as ARX(1,1),
    which misses its data by most of the output's sd. Judged at its worst gain, the model leaves
    only the safe seed (theta = 0, the open loop) in the safe set; its cost there is the noise's,
    which the identification measured, so the guard takes it as data instead of spending a query on
    it. Without that known cost the first query goes to the seed and the next ones creep up from
    it; with it every query is elsewhere, none is over the limit, and the last one goes further.
    The declared model is kept (``reference_model=False``), as where no flexible model fits the data."""
    from mixtune.evidence import ModelEvidence
    from mixtune.experiments.suite import SuiteConfig, _strategy, framed_pair, pair_tasks, true_cost
    from mixtune.experiments.sweep import run_streams
    from mixtune.study import Study

    fp = framed_pair(*pair_tasks(SuiteConfig(pairs=26, seed=0, n_mc=500))[25])
    assert fp.pair.family == "under" and (fp.pair.na, fp.pair.nb) == (1, 1)
    plant_ss, strategy_ss = run_streams(fp.streams, "auto")

    def queries():
        strategy = _strategy("auto", fp.problem, fp.framed["limit"], strategy_ss, {"reference_model": False})
        with Study.simulated(strategy) as study:
            study.optimize(fp.pair.plant(np.random.default_rng(plant_ss)), progress=False)
            return np.array([r.theta[0] for r in study.history() if r.kind == "query"])

    known = queries()
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(ModelEvidence, "known_cost", lambda self, theta: None)
        unknown = queries()
    assert unknown[0] == 0.0 and np.all(known > 0.0)
    assert known.max() > unknown.max()
    assert np.all(true_cost(fp.pair, fp.framed, known) < fp.framed["limit"])


def test_the_guard_keeps_its_veto_while_it_predicts_the_queries_and_loses_it_as_the_plant_gp_does_better():
    """``guard_weight``: the guard's Bayes factor against the plant GP, capped at 1. A plant that
    is the model keeps the guard's whole veto; a plant flat at the plant GP's prior mean, where the
    model's curve is a parabola, takes it away, query by query."""
    from mixtune.strategies.safe import guard_weight
    from mixtune.surrogates import SourceData

    box, grid = np.array([[0.0, 0.5]]), np.linspace(0.0, 0.5, 101)[:, None]

    def curve(t):
        return 1.0 + 40.0 * (np.asarray(t)[:, 0] - 0.2) ** 2

    qt = np.array([[0.05], [0.12], [0.2], [0.28]])
    noise = 0.02 * np.random.default_rng(0).standard_normal(4)

    def source(q_log):
        return SourceData(box, grid, curve(grid), np.full(101, 1e-4), qt, q_log, np.full(4, 0.02**2), 0.0)

    same, flat = source(curve(qt) + noise), source(2.0 + noise)
    assert [guard_weight(box, same.first(n), 2.0) for n in (1, 2, 3, 4)] == [1.0] * 4
    w = [guard_weight(box, flat.first(n), 2.0) for n in (1, 2, 3, 4)]
    assert w[0] == 1.0  # one query: nothing predicted yet
    assert 1.0 > w[1] > w[2] > w[3] and w[3] < 0.01
    # with a known seed in front, it is data to both sides and predicted by neither
    seeded = flat.first(3).with_point([[0.0]], 2.0, 1e-4)
    fits = {}
    ws = guard_weight(box, seeded, 2.0, fits, n_seed=1)
    assert ws < w[2] and set(fits) == {0, 1, 2}  # one more prediction: the first query's, from the seed
    assert guard_weight(box, seeded, 2.0, fits, n_seed=1) == ws


def test_a_misfitting_model_s_safe_set_is_vetoed_where_the_flexible_reference_sees_the_loop_ruined():
    """ARX(1,1) misses the prototype's data and, with a loose limit, calls the whole box safe; the
    flexible reference fitted to the same record sees the loop's return over the limit past about
    0.3, as the plant's own is. ``reference_veto`` removes exactly those candidates (the reference's
    noise-free return, computed here in closed form), keeps the seed, and leaves a model that fits
    its data alone. The declared model is kept (``reference_model=False``), as it is where the
    reference misses the data too."""
    from mixtune.checks import MAX_MISFIT
    from mixtune.plants import LTIPlant
    from mixtune.sysid import ARX

    true = make_plant("prototype", random_state=0)
    for est, vetoed in ((ARX(na=1, nb=1, nk=1, kernel="tc"), True), (ARX(na=10, nb=10, kernel="tc"), False)):
        problem = TuningProblem(n_mc=100, estimator=est)
        limit = 30 * float(true.expected_return(problem.policy, [0.0], problem.spec)[0])
        safety = Safety(safe_theta=(0.0,), limit=limit)
        plain, ref = (SafeSequential(problem, options=SafeOptions(reference_veto=v, reference_model=False), safety=safety,
                                     seed=0)
                      for v in (False, True))
        exp = plain.propose((), 0, problem.n_total)
        history = (Record(1, "identify", exp.n_samples, exp.u, true.identify(exp.u)),)
        p_safe, r_safe = plain.state(history).safe, ref.state(history).safe
        ev = ref.model_evidence(history)
        assert (ev.misfit > MAX_MISFIT) == vetoed
        if not vetoed:
            np.testing.assert_array_equal(r_safe.mask, p_safe.mask)
            continue
        num, den = ev.reference(1).input_polynomials()
        j_ref = LTIPlant(num, den, 0.0).expected_return(problem.policy, p_safe.theta[:, 0], problem.spec)
        want = p_safe.mask & (j_ref <= limit)
        want[p_safe.seed] = True
        np.testing.assert_array_equal(r_safe.mask, want)
        j_true = true.expected_return(problem.policy, p_safe.theta[:, 0], problem.spec)
        assert p_safe.mask.all() and np.any(j_true > limit)  # the misfitting model's set holds ruinous thetas
        assert np.all(j_true[r_safe.mask] <= limit) and r_safe.mask.sum() < p_safe.mask.sum()


def test_with_gain_correction_a_drifted_plant_is_judged_by_the_models_at_the_gain_it_showed():
    """The prototype's gain x1.4 after its identification (its optimum moves from 0.131 to 0.095):
    the first query, at the model's optimum, rejects the model. With ``gain_correction`` the
    queries' gain check measures the plant's gain (within 0.1 of 1.4) and the safe set and the
    surrogates take the sampled models at that gain; theta*'s true cost is no worse than without it
    in each of three seeds, and lower over the three."""
    from mixtune.plants import PROTOTYPE_A, PROTOTYPE_B, DriftingPlant
    from mixtune.study import Study

    problem = TuningProblem(n_mc=200)
    safety = Safety(safe_theta=(0.0,), limit=20.2)
    cost = {}
    for seed in range(3):
        for gain in (False, True):
            plant = DriftingPlant(PROTOTYPE_B, PROTOTYPE_A, gain=1.4, noise_variance=0.01, random_state=seed)
            strategy = SafeSequential(problem, options=SafeOptions(gain_correction=gain), safety=safety, seed=seed)
            with Study.simulated(strategy) as study:
                rec = study.optimize(plant, progress=False)
                history = study.history()
            assert strategy.veto_weight(history) is not None  # the drifted plant rejects the model
            cost[seed, gain] = float(plant.expected_return(problem.policy, rec.theta_star, problem.spec)[0])
            ev, plain = strategy.gain_corrected(history), strategy.model_evidence(history)
            if gain:
                b = plain.samples.orders.slices()["b"]
                measured = ev.samples.parameters[:, b].sum() / plain.samples.parameters[:, b].sum()
                assert abs(measured - 1.4) < 0.1
            else:
                assert ev is plain
        assert cost[seed, True] <= cost[seed, False] + 1e-9
    assert sum(cost[s, True] for s in range(3)) < sum(cost[s, False] for s in range(3))


def test_with_coloured_noise_the_checks_do_not_take_a_slow_disturbance_for_a_wrong_model():
    """The prototype with AR(1) output noise (pole 0.9, variance 0.04) and its right model
    ARX(10,10) TC, a 50-sample identification and one query at theta = 0.1, on 12 seeds: the
    output check that takes the noise for white finds the right model contradicted (p < 0.005 on
    some seed), the one that takes its colour from the flexible reference's residual never at
    the 1 % level, and the checks together reject it no more often."""
    from mixtune.asktell import Kind, Record
    from mixtune.plants import PROTOTYPE_A, PROTOTYPE_B, ColouredNoisePlant

    problem = TuningProblem(n_mc=200)
    outputs = {True: [], False: []}
    rejected = {True: 0, False: 0}
    for seed in range(12):
        rng = np.random.default_rng(seed)
        plant = ColouredNoisePlant(PROTOTYPE_B, PROTOTYPE_A, pole=0.9, noise_variance=0.04, random_state=rng)
        u = rng.standard_normal(50)
        run = plant.run(problem.policy, np.array([[0.1]]), problem.spec.L, problem.reference_signal())
        history = [Record(1, Kind.IDENTIFY, 50, u, plant.identify(u)),
                   Record(2, Kind.QUERY, 50, run.u, run.y, theta=np.array([0.1]), reference=run.r)]
        for coloured in (True, False):
            checks = SafeSequential(problem, options=SafeOptions(coloured_noise=coloured), seed=seed).model_checks(history)
            outputs[coloured].append(checks.simulation_p)
            rejected[coloured] += checks.rejected
    assert min(outputs[False]) < 0.005 and min(outputs[True]) >= 0.01, outputs
    assert rejected[True] <= rejected[False], rejected


def test_a_confirmed_model_is_not_gain_corrected_by_the_model_identified_after():
    """The prototype case's first run (its right model, ARX(10,10) TC): the query at the model's
    optimum confirms the model and the rest of the budget identifies. The sharper model of all the
    identification records finds the query's gain off at the 5 % level, the model the query was
    judged by does not; the gain correction leaves a confirmed model alone and theta* stays at the
    optimum (it moved to 4.8 % regret when corrected)."""
    from mixtune.experiments.mismatch import _ORDER, CASES, TrueCost, cost_limit
    from mixtune.experiments.sweep import run_streams
    from mixtune.study.study import simulate

    case = CASES["prototype"]
    problem = case.problem(1000)
    limit = cost_limit(case, problem)
    seq = np.random.SeedSequence([0, list(CASES).index("prototype")]).spawn(1)[0]
    plant_ss, strat_ss = run_streams(dict(zip(_ORDER, seq.spawn(len(_ORDER)))), "auto")
    # the search for an input nonlinearity off: its evidence asks this run for a second record first
    strategy = SafeSequential(problem, options=SafeOptions(find_limits=False), safety=Safety(safe_theta=(0.0,), limit=limit),
                              seed=strat_ss)
    rec, history = simulate(lambda: strategy, case.plant(np.random.default_rng(plant_ss)))
    assert [r.kind for r in history] == ["identify", "query", "identify"]
    assert strategy._gain_check(history)[1] < 0.05 <= strategy._gain_check(history[:2])[1]
    assert strategy.gain_corrected(history) is strategy.model_evidence(history)
    true = TrueCost(case, problem)
    assert true(np.array([rec.theta_star[0]]))[0] / true.optimum()[1] - 1 < 1e-3


def test_queries_quieter_than_the_model_s_noise_correct_it_and_open_the_safe_set():
    """The prototype identified under output noise of variance 1.5 (a stand-in for an error the
    model takes for noise), then queried at the open loop with its noise at 0.01: the models put
    the open loop's cost over the limit and veto every other theta. The output check's lower tail
    finds the query far quieter; with ``noise_correction`` the models run with the noise the query
    showed (its variance within a factor 2 of 0.01), more than the seed is safe, and the next
    step is another query, not the rest of the budget on identification. Without it the safe
    set stays the seed and the query is taken for a confirmation. Under the same noise in
    identification and queries, the correction finds nothing on most seeds."""
    from mixtune.asktell import Kind
    from mixtune.plants import PROTOTYPE_A, PROTOTYPE_B, LTIPlant

    problem = TuningProblem(n_mc=200)
    safety = Safety(safe_theta=(0.0,), limit=20.2)

    def history(seed, loud):
        rng = np.random.default_rng(seed)
        u = rng.standard_normal(50)
        y = LTIPlant(PROTOTYPE_B, PROTOTYPE_A, loud, rng).identify(u)
        run = LTIPlant(PROTOTYPE_B, PROTOTYPE_A, 0.01, rng).run(problem.policy, np.array([[0.0]]), problem.spec.L,
                                                                 problem.reference_signal())
        return (Record(1, Kind.IDENTIFY, 50, u, y),
                Record(2, Kind.QUERY, 50, run.u, run.y, theta=np.array([0.0]), reference=run.r))

    h = history(0, 1.5)
    on = SafeSequential(problem, options=SafeOptions(noise_correction=True), safety=safety, seed=0)
    off = SafeSequential(problem, safety=safety, seed=0)
    plain = on.model_evidence(h)
    scale = on.noise_scale(h)
    assert scale is not None
    assert 0.5 < scale * plain.estimator.output_noise_variance_ / 0.01 < 2.0
    assert on.noise_corrected(h).noise_scale == scale and off.noise_corrected(h) is off.model_evidence(h)
    assert off.state(h).safe.mask.sum() == 1 and on.state(h).safe.mask.sum() > 1
    assert on.propose(h, 2, 100).kind == Kind.QUERY
    assert off.propose(h, 2, 100).kind == Kind.IDENTIFY
    assert on.recommend(h).noise_scale == scale and off.recommend(h).noise_scale is None
    assert on.recommend(h).to_dict()["noise_scale"] == scale
    found = [SafeSequential(problem, options=SafeOptions(noise_correction=True), safety=safety,
                            seed=s).noise_scale(history(s, 0.01)) for s in range(10)]
    assert sum(f is not None for f in found) <= 2, found


def test_once_the_queries_confirm_the_model_their_records_identify_it_too():
    """With ``pool_queries`` the right model, confirmed by its query, is identified again from the
    identification records and the query's closed-loop record together: the same fit as the
    estimator's on every record (on this seed the noise is not taken for coloured, where ARX's white
    noise model would bias a closed-loop fit). The checks still judge the model the query did not see (the same
    with and without the option), and a model the query rejects is not pooled."""
    from mixtune.sysid import ARX
    from mixtune.sysid.base import clone

    safety = Safety(safe_theta=(0.0,), limit=20.2)
    right = TuningProblem(n_mc=200)
    *_, (history, state, _) = list(_run_safe(0, right, safety, split="adaptive", pool_queries=True))
    assert [r.kind for r in history] == ["identify", "query", "identify"]
    fit = clone(right.estimator).fit([r.u for r in history], [r.y for r in history])
    assert state.pooled and state.model.estimator.n_samples_ == fit.n_samples_ == 200
    np.testing.assert_allclose(state.model.estimator.parameters_, fit.parameters_, rtol=1e-8)
    on = SafeSequential(right, options=SafeOptions(split="adaptive", pool_queries=True), safety=safety, seed=0)
    off = SafeSequential(right, options=SafeOptions(split="adaptive"), safety=safety, seed=0)
    assert not off.state(history).pooled and off.state(history).model is off.model_evidence(history)
    assert on.model_checks(history).to_dict() == off.model_checks(history).to_dict()
    rec = on.recommend(history)
    assert rec.evidence.mb is on.state(history).model.curve and rec.evidence.estimator is not off.recommend(history).evidence.estimator
    biased = TuningProblem(n_mc=200, estimator=ARX(na=2, nb=2, nk=1, kernel="tc"))
    *_, (history, state, _) = list(_run_safe(1, biased, safety, split="adaptive", reference_model=False,
                                             pool_queries=True))
    assert "identify" not in [r.kind for r in history[1:]] and not state.pooled
