import numpy as np
import pytest

from mixtune.baselines import bo_on_plant, reinforce, score_function_gradient
from mixtune.problem import TuningProblem
from mixtune.strategies import next_query
from mixtune.fusion import FusionGP, GPDesign
from mixtune.plants import BudgetedPlant, make_plant


@pytest.mark.parametrize("baseline", [0.0, -2.0])
def test_score_function_gradient_matches_the_analytic_gradient_of_a_quadratic(rng, baseline):
    # R(z) = -(z - c)^2, z ~ N(mu, s^2): E[R] = -((mu - c)^2 + s^2)
    mu, log_std, c = 0.3, np.log(0.5), 1.0
    z = mu + np.exp(log_std) * rng.standard_normal(2_000_000)
    g_mu, g_ls = score_function_gradient(z, -(z - c) ** 2, mu, log_std, baseline)
    assert g_mu == pytest.approx(-2 * (mu - c), abs=0.01)
    assert g_ls == pytest.approx(-2 * np.exp(2 * log_std), abs=0.01)


def test_baseline_reduces_the_variance_of_the_estimate(rng):
    mu, log_std, c = 0.3, np.log(0.5), 1.0
    single = lambda b: [score_function_gradient(z, -(z - c) ** 2 - 10, mu, log_std, b)[0]
                        for z in mu + 0.5 * rng.standard_normal((4000, 1))]
    assert np.var(single(-10.5)) < 0.2 * np.var(single(0.0))


def test_reinforce_spends_the_budget_and_stays_in_theta():
    oracle = BudgetedPlant(make_plant("prototype", random_state=0), 500)
    res = reinforce(oracle, TuningProblem(), random_state=0)
    assert len(res.history) == 10 and oracle.remaining == 0
    assert all(0 <= h[0] <= 0.5 for h in res.history) and 0 <= res.theta_star[0] <= 0.5
    again = reinforce(BudgetedPlant(make_plant("prototype", random_state=0), 500), TuningProblem(), random_state=0)
    assert again.theta_star == res.theta_star


def test_bo_queries_where_ei_is_largest_and_spends_the_budget():
    gp = FusionGP((0, 1), GPDesign(warp="none")).fit([[0.1], [0.5], [0.9]], [5.0, 1.0, 5.0], [1e-4] * 3)
    assert abs(next_query(gp)[0] - 0.5) < 0.15
    oracle = BudgetedPlant(make_plant("prototype", random_state=1), 200)
    res = bo_on_plant(oracle, TuningProblem(), random_state=1)
    assert len(res.history) == 4 and oracle.remaining == 0 and 0 <= res.theta_star[0] <= 0.5
    assert [r.kind for r in oracle.records] == ["query"] * 4
    again = bo_on_plant(BudgetedPlant(make_plant("prototype", random_state=1), 200), TuningProblem(), random_state=1)
    assert again.theta_star == res.theta_star
    with pytest.raises(ValueError, match="does not allow one query"):
        bo_on_plant(BudgetedPlant(make_plant("prototype"), 10), TuningProblem())
