"""PI/PID in velocity form: the closed loop against python-control's feedback + forced_response."""

import control
import numpy as np
import pytest

from mixtune.closed_loop import simulate
from mixtune.plants import PROTOTYPE_A, PROTOTYPE_B
from mixtune.policies import PI, PID


def tf(num, den):
    """A polynomial pair in z^-1 as a discrete-time control.TransferFunction (padded to one length)."""
    n = max(len(num), len(den))
    pad = lambda p: np.r_[np.asarray(p, dtype=float), np.zeros(n - len(p))]
    return control.TransferFunction(pad(num), pad(den), True)


@pytest.mark.parametrize("policy, theta", [(PI(), [0.05, 0.02]), (PID(), [0.05, 0.02, 0.01]),
                                           (PI(), [-0.1, 0.05]), (PID(), [0.0, 0.03, -0.02])])
def test_the_closed_loop_equals_python_control(policy, theta):
    L = 60
    G = tf(PROTOTYPE_B, PROTOTYPE_A)
    cn, cd = policy.controller_polynomials(np.array([theta]))
    T = control.feedback(G * tf(cn[0], cd[0]), 1)
    ref = control.forced_response(T, T=np.arange(L), U=np.ones(L)).outputs
    y = simulate(PROTOTYPE_B, PROTOTYPE_A, policy, [theta], L, 1.0).y[0]
    np.testing.assert_allclose(y, ref, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("policy, theta", [(PI(), [0.3, 0.1]), (PID(), [0.3, 0.1, 0.2])])
def test_the_policy_is_the_velocity_recursion(policy, theta):
    """u_t = u_{t-1} + t1 (e_t - e_{t-1}) + t2 e_t [+ t3 (e_t - 2 e_{t-1} + e_{t-2})], zero initial values."""
    e = np.random.default_rng(0).standard_normal(30)
    state = policy.initial_state((1,))
    th = np.array([theta])
    u_prev, e1, e2 = 0.0, 0.0, 0.0
    for et in e:
        u, state = policy.step(th, np.array([1.0 - et]), np.array([1.0]), state)
        want = u_prev + theta[0] * (et - e1) + theta[1] * et + (theta[2] * (et - 2 * e1 + e2) if len(theta) == 3 else 0)
        assert u[0] == pytest.approx(want, rel=1e-12, abs=1e-12)
        u_prev, e2, e1 = want, e1, et
    # theta = 0 is the open loop
    u0, _ = policy.step(np.zeros((1, policy.n_params)), np.array([0.3]), np.array([1.0]), policy.initial_state((1,)))
    assert u0[0] == 0.0
