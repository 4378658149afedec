import numpy as np
import pytest

from mixtune.closed_loop import closed_loop_stable, expected_stage_costs, simulate, stability_interval
from mixtune.costs import ReturnSpec
from mixtune.plants import PROTOTYPE_A, PROTOTYPE_B, make_plant
from mixtune.policies import PI, PID, CallablePolicy, Integrator, Proportional, ThesisIntegrator

A, B = np.array(PROTOTYPE_A), np.array(PROTOTYPE_B)
SPEC = ReturnSpec(T=10, L=50)


def test_spec_facts_of_the_prototype():
    plant = make_plant("prototype")
    j = plant.expected_return(ThesisIntegrator(), [0, 0.1, 0.13, 0.2, 0.3, 0.5], SPEC)
    np.testing.assert_allclose(j[:5], [10.10, 8.247, 8.014, 12.71, 277.2], rtol=5e-4)
    assert 3.8e5 < j[5] < 4.0e5


@pytest.mark.parametrize(
    "policy, interval",
    [(ThesisIntegrator(), (-0.317, 0.069)), (Integrator(), (0.0, 0.047)), (Proportional(), (-0.426, 0.074))],
)
def test_stability_intervals_of_errata_1(policy, interval):
    (lo, hi), = stability_interval(B, A, policy, -1.0, 1.0)
    np.testing.assert_allclose([lo, hi], interval, atol=1e-3)


def test_exact_expected_cost_matches_monte_carlo_on_the_noisy_plant(rng):
    theta = np.array([0.0, 0.1, 0.2])
    n = 20000
    noise = 0.1 * rng.standard_normal((n, 3, SPEC.L))
    traj = simulate(B, A, ThesisIntegrator(), theta, SPEC.L, 1.0, noise=noise)
    j_mc = SPEC.returns((traj.y - 1.0) ** 2)
    exact = SPEC.returns(expected_stage_costs(B, A, ThesisIntegrator(), theta, SPEC.L, 0.01))
    se = j_mc.std(axis=0) / np.sqrt(n)
    assert np.all(np.abs(j_mc.mean(axis=0) - exact) < 4 * se)
    # and through the plant interface (one query at a time)
    plant = make_plant("prototype", random_state=0)
    runs = [SPEC.returns((plant.run(ThesisIntegrator(), 0.1, SPEC.L).y - 1) ** 2) for _ in range(2000)]
    assert abs(np.mean(runs) - exact[1]) < 4 * np.std(runs) / np.sqrt(2000)


def _loop_by_hand(b, a, theta, L, policy_fn):
    """Independent scalar simulation of one model under one theta."""
    x, u = np.zeros(L), np.zeros(L)
    up = 0.0
    for t in range(L):
        x[t] = sum(b[j] * u[t - j] for j in range(1, len(b)) if t - j >= 0) - sum(
            a[i] * x[t - i] for i in range(1, len(a)) if t - i >= 0
        )
        u[t] = policy_fn(theta, x[t], up)
        up = u[t]
    return x, u


def test_vectorised_simulation_equals_per_model_loop(rng):
    m = 7
    den = np.column_stack([np.ones(m), 0.2 * rng.standard_normal((m, 3))])
    num = np.column_stack([np.zeros(m), rng.standard_normal((m, 2))])
    theta = np.array([-0.3, 0.05, 0.4])
    traj = simulate(num, den, ThesisIntegrator(), theta, 30)
    for i in range(m):
        for k, th in enumerate(theta):
            x, u = _loop_by_hand(num[i], den[i], th, 30, lambda th, y, up: th * (up + 1.0 - y))
            np.testing.assert_allclose(traj.y[i, k], x, rtol=1e-10, atol=1e-12)
            np.testing.assert_allclose(traj.u[i, k], u, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("policy, theta", [(PI(), [[0.02, 0.02], [0.3, 0.2]]), (PID(), [[0.01, 0.01, 0.005], [0.2, 0.3, 0.2]]),
                                           (Proportional(), [[0.05], [1.0]]), (Integrator(), [[0.02], [0.3]])])
def test_controller_polynomials_agree_with_the_simulation(policy, theta):
    # the closed-loop stability from the transfer function matches whether the simulated error dies out
    stable = closed_loop_stable(B, A, policy, theta)
    traj = simulate(B, A, policy, theta, 3000, reference=0.0, noise=np.r_[1.0, np.zeros(2999)])
    decayed = np.abs(traj.y[:, -100:]).max(axis=-1) < 1e-6
    np.testing.assert_array_equal(stable, decayed)
    assert stable.tolist() == [True, False]


def test_callable_policy_and_input_checks():
    pol = CallablePolicy(lambda th, y, r, u: th[:, 0] * (u + r - y))
    a = simulate(B, A, pol, [0.1], 50).y
    b = simulate(B, A, ThesisIntegrator(), [0.1], 50).y
    np.testing.assert_allclose(a, b)
    with pytest.raises(ValueError, match="not linear"):
        expected_stage_costs(B, A, pol, [0.1], 50, 0.01)
    with pytest.raises(ValueError, match="direct feedthrough"):
        simulate([1.0, 0.5], [1.0, -0.5], ThesisIntegrator(), [0.1], 10)
    with pytest.raises(ValueError, match="dimension 2"):
        simulate(B, A, PI(), [[0.1, 0.2, 0.3]], 10)
    with pytest.raises(ValueError, match="horizon"):
        simulate(B, A, ThesisIntegrator(), [0.1], 10, reference=np.ones(9))


@pytest.mark.parametrize("policy, d", [(ThesisIntegrator(), 1), (Proportional(), 1), (Integrator(), 1), (PI(), 2), (PID(), 3)])
def test_characteristic_polynomial_path_equals_the_step_by_step_loop(rng, policy, d):
    # a noise-free loop of a linear policy runs through A_p A_c + B_p B_c; an actuator (here the
    # identity) forces the step-by-step loop, which must give the same signals
    m, L = 12, 40
    den = np.column_stack([np.ones(m), 0.3 * rng.standard_normal((m, 3))])
    num = np.column_stack([np.zeros(m), 0.3 * rng.standard_normal((m, 4))])
    theta = rng.uniform(-0.3, 0.5, (6, d))
    ref = np.sin(0.3 * np.arange(L))
    fast = simulate(num, den, policy, theta, L, ref)
    slow = simulate(num, den, policy, theta, L, ref, actuator=lambda u: u)
    assert fast.characteristic is not None and slow.characteristic is None
    ok = np.abs(slow.y) < 1e8  # the unstable loops agree too, until they overflow
    for a, b in ((fast.y, slow.y), (fast.u, slow.u), (fast.x, slow.x)):
        np.testing.assert_allclose(a[ok], b[ok], rtol=1e-9, atol=1e-9)
    # one plant (1-D polynomials) and the stability of the same polynomial
    one = simulate(num[0], den[0], policy, theta, L)
    np.testing.assert_allclose(one.y, simulate(num[0], den[0], policy, theta, L, actuator=lambda u: u).y, rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(closed_loop_stable(num, den, policy, theta).shape, (m, 6))


def test_an_input_weight_adds_its_exact_expected_cost(rng):
    """E[(y - r)^2 + w u^2] in closed form against many noisy runs, and the noise-free input term
    against the input the loop computes."""
    theta, w, nv, n = np.array([[0.05], [0.1]]), 30.0, 0.01, 4000
    spec = ReturnSpec(T=10, L=50, u_weight=w)
    e = np.sqrt(nv) * rng.standard_normal((n, 2, spec.L))
    tr = simulate(B, A, ThesisIntegrator(), theta, spec.L, 1.0, noise=e)
    j_mc = spec.returns(spec.stage_costs(tr.y, tr.u, tr.r))
    np.testing.assert_allclose(spec.stage_costs(tr.y, tr.u, tr.r), (tr.y - 1) ** 2 + w * tr.u**2)
    exact = spec.returns(expected_stage_costs(B, A, ThesisIntegrator(), theta, spec.L, nv, u_weight=w))
    se = j_mc.std(axis=0) / np.sqrt(n)
    assert np.all(np.abs(j_mc.mean(axis=0) - exact) < 4 * se)
    # the input term is not negligible here, so a closed form that dropped it would fail above
    plain = SPEC.returns(expected_stage_costs(B, A, ThesisIntegrator(), theta, SPEC.L, nv))
    assert np.all(exact - plain > 20 * se)
    with pytest.raises(Exception, match="u_weight"):
        ReturnSpec(u_weight=-1.0)
