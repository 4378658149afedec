import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from mixtune.envs import ENV_ID, GymPlant, SwingUpPendulum


def test_env_conforms_and_is_seeded():
    env = SwingUpPendulum()
    with pytest.warns(UserWarning):  # gymnasium's advice on unbounded / non-normalised boxes
        check_env(env)
    a = GymPlant(ENV_ID, seed=3).identify(np.full(20, 1.0))
    b = GymPlant(ENV_ID, seed=3).identify(np.full(20, 1.0))
    assert a.shape == (20,)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, GymPlant(ENV_ID, seed=4).identify(np.full(20, 1.0)))


def test_pendulum_physics_small_oscillation_period():
    # linearised rod pendulum: omega_n^2 = (m g l / 2) / (m l^2 / 3) = 1.5 g / l
    env = SwingUpPendulum(obs_noise_std=0.0, init_std=0.0, horizon=400, substeps=20)
    env.reset(seed=0)
    env._state = np.array([0.0, 0.05])
    phis = [env.step([0.0])[4]["state"][1] for _ in range(200)]
    crossings = np.flatnonzero(np.diff(np.sign(phis)) != 0)
    period = 2 * np.mean(np.diff(crossings)) * env.dt
    assert period == pytest.approx(2 * np.pi / np.sqrt(1.5 * 9.82), rel=0.03)


def test_gym_plant_runs_a_policy_like_every_plant():
    from mixtune.plants import BudgetedPlant, Plant
    from mixtune.policies import Proportional

    plant = GymPlant(gym.make(ENV_ID), output=1, seed=0)  # y = the angle
    assert isinstance(plant, Plant)
    oracle = BudgetedPlant(plant, 30)
    traj = oracle.run(Proportional(), 0.5, 15, reference=np.pi)
    assert traj.y.shape == traj.u.shape == (15,) and not traj.terminated
    # u_t = 0.5 (pi - y_t): the policy acted on the measured angle
    np.testing.assert_allclose(traj.u, 0.5 * (np.pi - traj.y))
    np.testing.assert_allclose(traj.y, [o[1] for o in plant.observations])
    assert oracle.remaining == 15
