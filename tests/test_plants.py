"""Plants: the protocol, the budgeted oracle, transfer functions, seeded noise."""

import numpy as np
import pytest

from mixtune.costs import ReturnSpec
from mixtune.errors import BudgetExceededError, MixtuneError
from mixtune.plants import BudgetedPlant, CallablePlant, LTIPlant, ManualPlant, Plant, make_plant
from mixtune.policies import ThesisIntegrator

SPEC = ReturnSpec(T=10, L=50)


def test_every_kind_of_plant_fits_the_protocol_and_the_oracle():
    lti = make_plant("prototype", noise_variance=0.0)
    state = {"y": 0.0, "hist": []}

    def reset():
        state["hist"] = []
        return 0.0

    def step(u):  # the same plant, one sample at a time
        state["hist"].append(u)
        return float(lti.model.simulate(np.r_[state["hist"], 0.0])[-1])

    stepped = CallablePlant(step, reset)
    manual = ManualPlant(lambda req: (req["u"], lti.identify(req["u"])) if req["kind"] == "identify"
                         else (lambda t: (t.u, t.y))(lti.run(ThesisIntegrator(), req["theta"], req["n_samples"], req["reference"])))
    u = np.random.default_rng(0).standard_normal(30)
    for plant in (lti, stepped, manual):
        assert isinstance(plant, Plant)
        oracle = BudgetedPlant(plant, 80)
        np.testing.assert_allclose(oracle.identify(u), lti.identify(u), atol=1e-12)
        traj = oracle.run(ThesisIntegrator(), 0.12, 50)
        ref = lti.run(ThesisIntegrator(), 0.12, 50)
        np.testing.assert_allclose(traj.y, ref.y, atol=1e-12)
        np.testing.assert_allclose(traj.u, ref.u, atol=1e-12)
        assert oracle.remaining == 0


def test_the_oracle_validates_before_it_charges():
    oracle = BudgetedPlant(make_plant("prototype", random_state=0), 200)
    for bad in (lambda: oracle.run(ThesisIntegrator(), [0.1, 0.2], 50), lambda: oracle.run(ThesisIntegrator(), 0.1, 50, np.ones(49)),
                lambda: oracle.identify([0.0, np.nan])):
        with pytest.raises(MixtuneError):
            bad()
    assert oracle.remaining == 200 and oracle.records == ()
    with pytest.raises(AttributeError):
        oracle.used = -1000  # the ledger is append-only
    for n in (float("nan"), -1, 2.5, "many"):
        with pytest.raises(MixtuneError, match="n_tot"):
            BudgetedPlant(make_plant("prototype"), n)


def test_tf_plants_take_num_then_den_everywhere():
    import control

    sys = control.tf([0.0, 0.5], [1.0, -0.5], dt=1)
    p = LTIPlant.from_transfer_function(sys)
    q = LTIPlant([0.0, 0.5], [1.0, -0.5])
    np.testing.assert_allclose(p.identify(np.ones(5)), q.identify(np.ones(5)))
    np.testing.assert_allclose(q.identify(np.ones(4)), [0.0, 0.5, 0.75, 0.875])  # y_t = 0.5 y_{t-1} + 0.5 u_{t-1}


def test_budget_is_enforced_and_recorded():
    oracle = BudgetedPlant(make_plant("prototype", random_state=0), n_total=200)
    oracle.identify(np.ones(100))
    oracle.query(ThesisIntegrator(), 0.1, SPEC)
    oracle.query(ThesisIntegrator(), 0.2, SPEC)
    with pytest.raises(BudgetExceededError, match="0 remain"):
        oracle.query(ThesisIntegrator(), 0.3, SPEC)
    with pytest.raises(BudgetExceededError):
        oracle.identify(np.ones(1))
    assert oracle.used == 200 and [r.kind for r in oracle.records] == ["identification", "query", "query"]
    assert oracle.records[2].theta.tolist() == [0.2] and oracle.records[2].cost.shape == (50,)


def test_plant_noise_is_seeded():
    a = make_plant("prototype", random_state=3).identify(np.ones(20))
    b = make_plant("prototype", random_state=3).identify(np.ones(20))
    np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="unknown plant"):
        make_plant("motor")


def test_coloured_noise_has_its_variance_and_correlation_and_an_exact_cost():
    from mixtune.costs import ReturnSpec
    from mixtune.plants import ColouredNoisePlant
    from mixtune.policies import ThesisIntegrator

    plant = ColouredNoisePlant([0, 0.5, 0.2], [1, -0.6, 0.1], pole=0.8, noise_variance=0.04, random_state=0)
    e = plant.identify(np.zeros(200000))  # the noise alone
    assert abs(e[100:].var() - 0.04) < 0.002
    assert abs(np.corrcoef(e[101:], e[100:-1])[0, 1] - 0.8) < 0.01
    spec, theta = ReturnSpec(T=10, L=50), np.array([[0.05], [0.2]])
    exact = plant.expected_return(ThesisIntegrator(), theta, spec)
    from mixtune.closed_loop import simulate

    tr = simulate(plant.num, plant.den, ThesisIntegrator(), theta, 50, 1.0, noise=plant._noise((3000, 2, 50)))
    runs = spec.returns((tr.y - 1) ** 2).T  # 2 thetas x 3000 runs, each its own coloured noise
    se = runs.std(axis=1) / np.sqrt(3000)
    assert np.all(np.abs(runs.mean(axis=1) - exact) < 4 * se)
    white = LTIPlant([0, 0.5, 0.2], [1, -0.6, 0.1], noise_variance=0.04).expected_return(ThesisIntegrator(), theta, spec)
    assert abs(exact[1] - white[1]) > 5 * se[1]  # the colour matters: the white closed form would fail
