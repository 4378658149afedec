"""A simulator as the model-based source, state feedback, and the full-state Gymnasium plant."""

import control
import numpy as np
import pytest

from mixtune.acquisition import Safety
from mixtune.cartpole import CartPoleEnv, CartPoleParams, CartPoleSimulator, cartpole_cost
from mixtune.costs import ReturnSpec
from mixtune.envs import GymPlant
from mixtune.errors import MixtuneError
from mixtune.plants import PROTOTYPE_A, PROTOTYPE_B, LTIPlant
from mixtune.policies import PI, LQRPolicy
from mixtune.simulators import CallableSimulator, GymSimulator, LTISimulator, simulator_cost
from mixtune.problem import TuningProblem
from mixtune.strategies import FixedSplit, SafeOptions, SafeSequential
from mixtune.study import Study

SPEC = ReturnSpec(T=20, L=100, cost=cartpole_cost)
DESIGN = CartPoleParams(half_length=0.35)


def lqr():
    return LQRPolicy(*CartPoleEnv(DESIGN).linearize(), index=(0, 2))


def episode_returns(plant, policy, theta, n):
    out = []
    for _ in range(n):
        tr = plant.run(policy, theta, SPEC.L, 0.0)
        out.append(float(SPEC.returns(SPEC.stage_costs(tr.y, tr.u, tr.r))))
    return np.array(out)


def test_the_lqr_policy_is_control_dlqr_vectorised_over_thetas_and_models():
    pol = lqr()
    thetas = np.array([[0.0, 0.0], [1.0, 2.0], [-1.0, 3.0]])
    K = pol.gains(thetas)
    for th, k in zip(thetas, K):
        Kc, _, _ = control.dlqr(pol.A, pol.B, np.diag([10 ** th[0], 1, 10 ** th[1], 1]), np.eye(1))
        np.testing.assert_allclose(k, Kc[0], rtol=1e-8)
    x = np.random.default_rng(0).standard_normal((5, 3, 4))  # 5 models x 3 thetas x 4 states
    u, _ = pol.step(thetas, x, 0.0, pol.initial_state((5, 3)))
    np.testing.assert_allclose(u, -np.einsum("kn,mkn->mk", K, x))
    assert pol.param_names == ("log10_q_x0", "log10_q_x2")
    with pytest.raises(MixtuneError, match="single-input"):
        LQRPolicy(np.eye(2), np.eye(2))


def test_the_cartpole_simulator_matches_episodes_of_the_gymnasium_plant():
    """Two independent Monte Carlo estimates of one expectation: the vectorised simulator and
    the Gymnasium environment stepped by GymPlant (and by GymSimulator) agree within their errors."""
    pol, theta = lqr(), np.array([1.0, 2.0])
    sim = simulator_cost(CartPoleSimulator(), pol, theta[None, :], SPEC, np.zeros(SPEC.L), 4000, 0)
    plant = episode_returns(GymPlant(CartPoleEnv(max_steps=10**6), output=None, seed=1), pol, theta, 400)
    se = np.sqrt(sim.var[0] / 4000 + plant.var(ddof=1) / plant.size)
    assert abs(sim.mean[0] - plant.mean()) < 4 * se
    gym_sim = GymSimulator(lambda rng: CartPoleEnv(max_steps=10**6), output=None)
    g = simulator_cost(gym_sim, pol, theta[None, :], SPEC, np.zeros(SPEC.L), 200, 5)
    se = np.sqrt(sim.var[0] / 4000 + g.var[0] / 200)
    assert abs(sim.mean[0] - g.mean[0]) < 4 * se
    # a fall costs FALL_COST per step from then on, in both
    far = np.array([[4.0, -2.0]])
    assert simulator_cost(CartPoleSimulator(), pol, far, SPEC, np.zeros(SPEC.L), 50, 0).unstable_fraction[0] == 1.0
    tr = GymPlant(CartPoleEnv(max_steps=10**6), output=None, seed=1).run(pol, far[0], SPEC.L, 0.0)
    assert tr.terminated and tr.y.shape == (SPEC.L, 4) and cartpole_cost(tr.y, tr.u, 0.0)[-1] == 1.0


def test_the_cartpole_simulator_samples_its_parameters_and_repeats_with_a_seed():
    pol, theta = lqr(), np.array([[1.0, 2.0], [2.0, 1.0]])
    sim = CartPoleSimulator(DESIGN, uncertainty={"half_length": 0.1}, init_spread=0.0, init_state=(0, 0, 0.1, 0),
                            sensor_noise=0.0)
    a, _ = sim.returns(pol, theta, SPEC, np.zeros(SPEC.L), 30, 4)
    b, _ = sim.returns(pol, theta, SPEC, np.zeros(SPEC.L), 30, 4)
    np.testing.assert_array_equal(a, b)
    assert np.std(a[:, 0]) > 0  # the pole lengths differ (no other randomness is left)
    nominal, _ = CartPoleSimulator(DESIGN, init_spread=0.0, init_state=(0, 0, 0.1, 0), sensor_noise=0.0).returns(
        pol, theta, SPEC, np.zeros(SPEC.L), 3, 4)
    np.testing.assert_allclose(nominal, nominal[:1].repeat(3, 0))  # no uncertainty: every variant alike
    with pytest.raises(MixtuneError, match="uncertainty"):
        CartPoleSimulator(uncertainty={"pole_length": 0.1})


def test_an_lti_simulator_without_uncertainty_gives_the_exact_cost_of_the_plant():
    spec, theta = ReturnSpec(), np.array([[-0.1, 0.08], [0.0, 0.05], [0.1, 0.1]])
    sys = control.tf(list(PROTOTYPE_B), list(PROTOTYPE_A), True)
    sim = LTISimulator((PROTOTYPE_B, PROTOTYPE_A), noise_variance=0.01)
    mb = simulator_cost(sim, PI(), theta, spec, np.ones(spec.L), 4, 0)
    exact = LTIPlant(PROTOTYPE_B, PROTOTYPE_A, 0.01).expected_return(PI(), theta, spec)
    np.testing.assert_allclose(mb.returns, np.tile(exact, (4, 1)), rtol=1e-10)
    assert sys.dt is True  # a control system is accepted too, to the same cost
    np.testing.assert_allclose(simulator_cost(LTISimulator(sys, noise_variance=0.01), PI(), theta, spec,
                                              np.ones(spec.L), 2, 0).mean, exact, rtol=1e-10)
    unsure = LTISimulator(sys, uncertainty=0.02, noise_variance=0.01)
    r1 = simulator_cost(unsure, PI(), theta, spec, np.ones(spec.L), 50, 3)
    r2 = simulator_cost(unsure, PI(), theta, spec, np.ones(spec.L), 50, 3)
    np.testing.assert_array_equal(r1.returns, r2.returns)
    assert np.all(r1.var > 0) and np.all(r1.unstable_fraction >= 0)
    with pytest.raises(MixtuneError, match="relative sd"):
        LTISimulator(sys, uncertainty=-1.0)


def test_a_callable_simulator_gets_one_generator_per_variant_common_to_every_theta():
    sim = CallableSimulator(lambda th, rng: th[:, 0] ** 2 + rng.standard_normal())
    theta = np.array([[0.0], [1.0], [2.0]])
    r, _ = sim.returns(None, theta, ReturnSpec(), None, 20, 9)
    np.testing.assert_allclose(r[:, 1] - r[:, 0], 1.0)  # common random numbers across thetas
    np.testing.assert_allclose(r[:, 2] - r[:, 0], 4.0)
    assert np.std(r[:, 0]) > 0.5
    with pytest.raises(MixtuneError, match="returned 1 values for 3 thetas"):
        CallableSimulator(lambda th, rng: 0.0).returns(None, theta, ReturnSpec(), None, 2, 0)


def test_strategies_use_the_simulator_as_the_model_and_spend_the_budget_on_queries():
    from scipy.stats import qmc

    box = np.array([[-0.2, 0.2], [0.0, 0.2]])
    grid = box[:, 0] + qmc.Sobol(2, seed=1).random(64) * (box[:, 1] - box[:, 0])
    exact = TuningProblem(policy=PI(), bounds=box, grid=grid, n_mc=2,
                    simulator=LTISimulator((PROTOTYPE_B, PROTOTYPE_A), noise_variance=0.01))
    plant = LTIPlant(PROTOTYPE_B, PROTOTYPE_A, 0.01, 0)
    with Study.simulated(FixedSplit(exact, 0)) as study:
        rec = study.optimize(plant, progress=False)
        assert study.history() == ()  # the simulator alone: not one plant sample
    j = plant.expected_return(PI(), rec.theta_star[None, :], exact.spec)[0]
    assert j < 1.01 * 1.129  # an exact simulator finds the true optimum of this box (tests/test_controllers.py)
    sim = LTISimulator((PROTOTYPE_B, PROTOTYPE_A), uncertainty=0.01, noise_variance=0.01)
    problem = TuningProblem(policy=PI(), bounds=box, grid=grid, n_mc=100, simulator=sim)
    auto = SafeSequential(problem, safety=Safety(safe_theta=(0.0, 0.0), limit=20.2), seed=0)
    assert (auto.n_mb, auto.n_queries) == (0, 4)
    with Study.simulated(auto) as study:
        study.optimize(plant, progress=False)
        kinds = [r.kind for r in study.history()]
    assert kinds == ["query"] * 4
    with pytest.raises(MixtuneError, match="nothing is identified"):
        FixedSplit(problem, 1, n_mb=50)


def test_with_a_simulator_a_query_s_variance_is_the_simulator_s_scatter_between_runs():
    """A cart-pole query is one run from the same push: its first windows hold the transient, and
    (5.36) reads their scatter as noise, many times the scatter of the return from one run to the
    next. The default (query_variance='run') takes the spread of the simulator's episodes at the
    queried theta: the design model's scatter between runs (with its parameter uncertainty), which
    is not the plant's (its pole is 30 % short) but far nearer to it. 'model' floors (5.36) by it,
    'own' keeps (5.36)."""
    from mixtune.experiments.controllers import TASKS

    task = TASKS["cartpole"]
    problem = task.problem(60)
    strat = SafeSequential(problem, safety=Safety(safe_theta=(0.0, 0.0), limit=2.0), seed=0)
    with Study.simulated(strat) as study:
        study.optimize(task.plant(1), progress=False)
        history = study.history()
    assert all(r.y.shape == (100, 4) for r in history)  # the measured state is recorded
    mf = strat.model_free(history)
    q = np.array([e.theta for e in mf])
    mean = np.array([e.mean for e in mf])
    own = np.array([e.var_mean for e in mf])
    spread = strat.model_returns(history, q).var(axis=0, ddof=1)
    # the plant's own scatter between runs: 400 runs of the true cart-pole at each queried theta
    plant = simulator_cost(CartPoleSimulator(init_state=(0.0, 0.0, 0.1, 0.0), init_spread=0.0), task.policy, q,
                           task.spec, np.zeros(task.spec.L), 400, 7).var
    assert np.all(own > 4.0 * plant)
    off_run, off_own = np.abs(np.log(spread / plant)), np.abs(np.log(own / plant))
    assert np.all(off_run < off_own) and np.median(off_own - off_run) > 1.0  # nearer at each, by e at the median
    # log-scale variances: var / mean^2 (delta method); the default's state is the study's own
    np.testing.assert_allclose(strat.state(history).source.q_var * mean**2, spread, rtol=1e-10)
    ev = strat.model_evidence(history)
    for kind, expected in (("model", np.maximum(spread, own)), ("own", own)):
        s = SafeSequential(problem, options=SafeOptions(query_variance=kind), seed=0)
        np.testing.assert_allclose(s._query_variances(ev, mf, q, 0.0), expected, rtol=1e-10)


def test_a_full_state_record_goes_through_the_store_and_the_export(tmp_path):
    pol = lqr()
    problem = TuningProblem(n_total=200, spec=SPEC, policy=pol, bounds=((-1.0, 3.0), (-1.0, 3.0)),
                      grid=np.array([[0.0, 0.0], [1.0, 1.0]]), n_mc=10, reference=0.0,
                      simulator=CartPoleSimulator(DESIGN))
    with Study.simulated(FixedSplit(problem, 2, seed=0)) as study:
        study.optimize(GymPlant(CartPoleEnv(max_steps=10**6), output=None, seed=0), progress=False)
        history = study.history()
        paths = study.export(tmp_path / "e")
    assert [r.y.shape for r in history] == [(100, 4), (100, 4)]
    header = paths[1].read_text().splitlines()[0]
    assert header == "id,t,u,y0,y1,y2,y3,r"
    with pytest.raises(MixtuneError, match="whole state"):
        GymPlant(CartPoleEnv(), output=None).identify(np.zeros(10))
