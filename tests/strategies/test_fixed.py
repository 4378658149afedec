"""The thesis's fixed splits, BO on the plant, and the registry of strategy names."""

import numpy as np
import pytest

from mixtune.asktell import Kind
from mixtune.checks import noise_dof
from mixtune.errors import MixtuneError
from mixtune.estimate import model_based_cost
from mixtune.plants import make_plant
from mixtune.policies import PI
from mixtune.problem import TuningProblem
from mixtune.strategies import STRATEGIES, BOPlant, FixedSplit, SafeSequential, make_strategy, split_of, strategy_names
from mixtune.study import Study


def test_splits_of_the_prototype():
    st = TuningProblem()
    assert strategy_names(st) == ["model-based", "mixed-1", "mixed-2", "mixed-3", "model-free"]
    assert [split_of(n, st) for n in strategy_names(st)] == [(200, 0), (150, 1), (100, 2), (50, 3), (0, 4)]
    with pytest.raises(ValueError, match="do not fit"):
        split_of("mixed-5", st)
    with pytest.raises(ValueError, match="inside Theta"):
        TuningProblem(grid=np.array([0.0, 0.7]))


def test_a_simulated_study_spends_exactly_the_budget():
    st = TuningProblem(n_mc=20)
    strategy = make_strategy("mixed-2", st, seed=0)
    study = Study.simulated(strategy)
    study.optimize(make_plant("prototype", random_state=0), progress=False)
    d = strategy.evidence(study.history())
    assert d.n_mb == 100 and len(d.mf) == 2 and d.mb.returns.shape == (20, 6)
    assert all(0 <= e.theta[0] <= 0.5 for e in d.mf)
    assert study.status(with_best=False)["budget"] == {"n_tot": 200, "used": 200, "reserved": 0, "left": 0}


def test_a_fixed_split_identifies_once_then_queries_uniformly_and_reproducibly():
    problem = TuningProblem(policy=PI(), bounds=((-0.2, 0.2), (0.0, 0.2)), grid=[[0.0, 0.0]], n_mc=20)
    a, b, c = (FixedSplit(problem, 2, seed=s) for s in (3, 3, 4))
    first = a.propose((), 0, 200)
    assert first.kind == Kind.IDENTIFY and first.n_samples == 100 and np.isclose(np.std(first.u), 1.0, atol=0.2)
    np.testing.assert_array_equal(first.u, b.propose((), 0, 200).u)  # the same seed, the same input
    assert not np.array_equal(first.u, c.propose((), 0, 200).u)
    with Study.simulated(a) as study:
        study.optimize(make_plant("prototype", random_state=0), progress=False)
        history = study.history()
    q = np.array([r.theta for r in history if r.kind == Kind.QUERY])
    assert [r.kind for r in history] == ["identify", "query", "query"] and a.propose(history, 3, 0) is None
    assert np.all((q >= [-0.2, 0.0]) & (q <= [0.2, 0.2])) and len({tuple(t) for t in q}) == 2
    assert (a.n_planned_identification, a.n_planned_queries) == (100, 2)


def test_bo_on_the_plant_never_uses_the_model():
    problem = TuningProblem(n_mc=20)
    bo = BOPlant(problem, seed=0)
    with Study.simulated(bo) as study:
        rec = study.optimize(make_plant("prototype", random_state=0), progress=False)
        history = study.history()
    assert [r.kind for r in history] == ["query"] * 4 and rec.evidence.mb is None
    assert bo.evidence(history).n_mb == 0 and len(rec.evidence.mf) == 4


def _bo_queries(seed, n_total=500, **kw):
    problem = TuningProblem(policy=PI(), bounds=((-0.2, 0.2), (0.0, 0.2)), grid=[[0.0, 0.0]], n_total=n_total)
    with Study.simulated(BOPlant(problem, seed=seed, **kw)) as study:
        study.optimize(make_plant("prototype", random_state=seed), progress=False)
        return np.array([r.theta for r in study.history() if r.kind == Kind.QUERY])


def test_bo_does_not_ask_a_theta_the_plant_has_answered():
    # with seed 2 this PI study asked (-0.032, 0.028) from the 8th query on, nine times in ten
    q = _bo_queries(2)
    unit = q / np.array([0.4, 0.2])
    dist = np.abs(unit[:, None, :] - unit[None, :, :]).max(axis=2)
    assert q.shape == (10, 2) and dist[np.triu_indices(10, 1)].min() >= 0.01
    again = _bo_queries(2, replicates=True) / np.array([0.4, 0.2])  # allowed: LogEI goes back to its incumbent
    assert np.abs(again[:, None, :] - again[None, :, :]).max(axis=2)[np.triu_indices(10, 1)].min() < 0.01


def test_bos_candidates_depend_on_the_seed():
    from mixtune.fusion import FusionGP
    from mixtune.strategies import next_query

    gp = FusionGP(((0.0, 1.0), (0.0, 1.0))).fit(np.array([[0.2, 0.2], [0.8, 0.3], [0.5, 0.9]]),
                                                   np.array([1.0, 2.0, 3.0]), np.full(3, 1e-2))
    a, b, c = (next_query(gp, 64, np.random.default_rng(s), n_starts=0) for s in (0, 0, 1))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_the_registry_builds_every_name_and_refuses_others():
    problem = TuningProblem(n_mc=20)
    assert set(STRATEGIES) == {"auto", "model-based", "mixed", "model-free", "bo-plant", "safeopt", "simc", "relay"}
    built = {n: make_strategy(n, problem, seed=0) for n in ("auto", "model-based", "mixed-2", "model-free", "bo-plant")}
    assert isinstance(built["auto"], SafeSequential) and isinstance(built["bo-plant"], BOPlant)
    assert [(s.n_planned_identification, s.n_planned_queries) for s in built.values()] == \
        [(50, 3), (200, 0), (100, 2), (0, 4), (0, 4)]
    assert make_strategy("mixed", problem, n_queries=3).name == "mixed-3"
    with pytest.raises(MixtuneError, match="unknown strategy 'fancy'; choose from model-based, mixed-1"):
        make_strategy("fancy", problem)


def test_a_fit_that_did_not_converge_is_said_in_the_recommendation(monkeypatch):
    import mixtune.fusion

    problem = TuningProblem(n_mc=20)
    strategy = FixedSplit(problem, 2, seed=0)
    with Study.simulated(strategy) as study:
        study.optimize(make_plant("prototype", random_state=0), progress=False)
        history = study.history()
    assert strategy.recommend(history).fit_warning is None and "fit_warning" not in strategy.recommend(history).to_dict()
    monkeypatch.setattr(mixtune.fusion, "fit_seeded", lambda model: "ABNORMAL_TERMINATION_IN_LNSRCH")
    rec = FixedSplit(problem, 2, seed=0).recommend(history)
    assert rec.fit_warning == "ABNORMAL_TERMINATION_IN_LNSRCH" and rec.to_dict()["fit_warning"] == rec.fit_warning


def test_the_model_based_band_keeps_the_models_spread_and_covers_the_true_cost():
    # the model is right (ARX(10,10) on plant (5.37)), 101 model-based points: the band of theta*'s
    # cost is the posterior's and holds the exact expected cost in about 95 % of runs; the fusion
    # GP's own band averages the models' spread over the points away and misses it in half
    from dataclasses import replace

    problem, truth = TuningProblem(n_mc=50), make_plant("prototype")
    problem = replace(problem, grid=np.linspace(0.0, 0.5, 101))
    inside, gp_inside = [], []
    for s in range(12):
        with Study.simulated(FixedSplit(problem, 0, seed=s)) as study:
            rec = study.optimize(make_plant("prototype", random_state=100 + s), progress=False)
        j = truth.expected_return(problem.policy, rec.theta_star[None, :], problem.spec)[0]
        m, v = rec.surrogate.predict(rec.theta_star[None, :], warped=True)
        inside.append(rec.band[0] <= j <= rec.band[1])
        gp_inside.append(abs(np.log(j) - m[0]) <= 1.96 * np.sqrt(v[0]))
    assert sum(inside) >= 11 and sum(gp_inside) <= 8


def _pid_model_based(seed):
    from mixtune.experiments.controllers import TASKS

    task = TASKS["pid"]
    problem = task.problem(n_mc=50)
    strategy = FixedSplit(problem, 0, seed=seed)
    with Study.simulated(strategy) as study:
        rec = study.optimize(task.plant(np.random.default_rng(100 + seed)), progress=False)
        history = study.history()
    return task, problem, rec, strategy.model_evidence(history)


def test_the_noise_estimates_share_of_the_band_follows_from_the_cost_being_linear_in_it():
    # the cost is linear in the noise variance a model is given: the share of it that noise makes
    # is (J(2 s2) - J(s2)) / J(s2), a route independent of the noise-free run spread_at takes
    from mixtune.evidence import model_spread

    task, problem, rec, ev = _pid_model_based(0)
    th = rec.theta_star[None, :]
    noise_term = ev.spread_at(th) - model_spread(ev.cost_at(th))
    nv = ev.estimator.unbiased_output_noise_variance_
    twice = model_based_cost(ev.samples, problem.policy, th, problem.spec, problem.reference_signal(),
                             noise="exact", noise_variance=2 * nv).returns[:, 0]
    once = ev.cost_at(th).returns[:, 0]
    share = np.mean((twice - once) / once)
    assert 0.3 < share < 0.45  # PID on plant (5.37): J = J_0 + 13.5 sigma^2, J_0 = 0.23
    assert noise_term == pytest.approx(share ** 2 * 2 / noise_dof(ev.estimator), rel=1e-6)


@pytest.mark.slow
def test_the_band_keeps_the_uncertainty_of_the_noise_estimate_where_noise_makes_the_cost():
    # PID on plant (5.37): output noise makes about 37 % of the cost (J = J_0 + 13.5 sigma^2), and
    # the noise variance estimated from 200 samples is off by 10 % (sd): the band of the sampled
    # models alone (about +-2 %) misses the exact expected cost in most runs; with the noise
    # estimate's own variance (2 / n, a chi-square's) it holds it in most
    from mixtune.evidence import model_spread

    inside, models_only = [], []
    for s in range(10):
        task, problem, rec, ev = _pid_model_based(s)
        th = rec.theta_star[None, :]
        j = task.true_cost(th)[0]
        noise_term = ev.spread_at(th) - model_spread(ev.cost_at(th))
        m = np.log(rec.predicted_cost)
        var = ((np.log(rec.band[1]) - m) / 1.96) ** 2
        inside.append(rec.band[0] <= j <= rec.band[1])
        models_only.append(abs(np.log(j) - m) <= 1.96 * np.sqrt(var - noise_term))
    assert sum(inside) >= 8 and sum(models_only) <= 2  # measured: 8 and 0 of 10
