"""The cart-pole environment, its linearisation and the LQR gains."""

import control
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from mixtune.cartpole import CartPoleEnv, CartPoleParams, _derivatives, lqr_gain
from mixtune.errors import MixtuneError


def test_it_is_a_gymnasium_env_and_reproducible_with_a_seed():
    env = CartPoleEnv()
    check_env(env, skip_render_check=True)
    runs = []
    for _ in range(2):
        obs, _ = env.reset(seed=7)
        out = [obs]
        for _ in range(20):
            obs, *_ = env.step(np.array([1.0], dtype=np.float32))
            out.append(obs)
        runs.append(np.array(out))
    np.testing.assert_array_equal(runs[0], runs[1])


def test_the_linearisation_matches_finite_differences_of_the_nonlinear_step():
    env = CartPoleEnv(CartPoleParams(half_length=0.35))
    A, B = env.linearize()
    p = env.params
    step = lambda s, f: s + p.tau * _derivatives(p, s, f)
    h = 1e-6
    fd_a = np.column_stack([(step(h * e, 0.0) - step(-h * e, 0.0)) / (2 * h) for e in np.eye(4)])
    fd_b = (step(np.zeros(4), h) - step(np.zeros(4), -h)) / (2 * h)
    np.testing.assert_allclose(A, fd_a, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(B[:, 0], fd_b, rtol=1e-6, atol=1e-9)
    assert np.max(np.abs(np.linalg.eigvals(A))) > 1  # upright is unstable


def test_the_lqr_gain_equals_control_dlqr_and_stabilises_the_design_model():
    A, B = CartPoleEnv(CartPoleParams(half_length=0.35)).linearize()
    for theta in ([0.0, 0.0], [1.0, 2.0], [-1.0, 0.5, 0.0, 1.0]):
        K = lqr_gain(A, B, theta)
        q = np.ones(4)
        q[: len(theta)] = 10.0 ** np.asarray(theta)
        Kc, _, _ = control.dlqr(A, B, np.diag(q), np.eye(1))
        np.testing.assert_allclose(K, Kc, rtol=1e-8)
        assert np.max(np.abs(np.linalg.eigvals(A - B @ K))) < 1
    with pytest.raises(MixtuneError, match="at most 4"):
        lqr_gain(A, B, np.zeros(5))


def test_lqr_from_a_short_pole_model_balances_the_true_pole_and_a_fall_costs_the_penalty():
    design = CartPoleEnv(CartPoleParams(half_length=0.35))
    K = lqr_gain(*design.linearize(), [0.0, 1.0])
    env = CartPoleEnv(max_steps=200)
    obs, _ = env.reset(seed=1)
    total, done = 0.0, False
    while not done:
        obs, r, term, trunc, _ = env.step(-K @ obs.astype(float))
        total += r
        done = term or trunc
    assert not term and total > -5.0
    obs, _ = env.reset(seed=1)
    for _ in range(200):  # no control: the pole falls
        obs, r, term, trunc, _ = env.step(np.zeros(1))
        if term:
            break
    assert term and r <= -100.0
