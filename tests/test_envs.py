import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from mixtune.envs import ENV_ID, GymPlant, SwingUpPendulum


def test_env_conforms_and_is_seeded():
    env = SwingUpPendulum()
    with pytest.warns(UserWarning):  # gymnasium's advice on unbounded / non-normalised boxes
        check_env(env)
    a = GymPlant(ENV_ID, seed=3).experiment(np.full(20, 1.0))
    b = GymPlant(ENV_ID, seed=3).experiment(np.full(20, 1.0))
    np.testing.assert_array_equal(a[0], b[0])
    assert not np.array_equal(a[0], GymPlant(ENV_ID, seed=4).experiment(np.full(20, 1.0))[0])


def test_pendulum_physics_small_oscillation_period():
    # linearised rod pendulum: omega_n^2 = (m g l / 2) / (m l^2 / 3) = 1.5 g / l
    env = SwingUpPendulum(obs_noise_std=0.0, init_std=0.0, horizon=400, substeps=20)
    env.reset(seed=0)
    env._state = np.array([0.0, 0.05])
    phis = [env.step([0.0])[4]["state"][1] for _ in range(200)]
    crossings = np.flatnonzero(np.diff(np.sign(phis)) != 0)
    period = 2 * np.mean(np.diff(crossings)) * env.dt
    assert period == pytest.approx(2 * np.pi / np.sqrt(1.5 * 9.82), rel=0.03)


def test_gym_plant_runs_a_policy():
    obs, act, rew = GymPlant(gym.make(ENV_ID), seed=0).run_policy(lambda o: -0.5 * o[0], 15)
    assert obs.shape == (16, 2) and act.shape == (15, 1) and rew.shape == (15,)
