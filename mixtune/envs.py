"""Gymnasium environments and the adapter that makes any Gymnasium env a mixtune plant."""

from __future__ import annotations

import numpy as np
import gymnasium as gym
from gymnasium import spaces

from .closed_loop import Trajectory, reference_signal
from .errors import MixtuneError
from .plants import SteppedPlant, _one_theta

__all__ = ["SwingUpPendulum", "GymPlant", "pendulum_dynamics", "ENV_ID"]

ENV_ID = "mixtune/PendulumSwingUp-v0"


def pendulum_dynamics(state, u, *, length=1.0, mass=1.0, friction=0.01, g=9.82):
    """Time derivative of ``[omega, phi]`` of a rod pendulum (``phi = 0`` hanging down)."""
    omega, phi = state
    domega = (u - friction * omega - mass * g * length * np.sin(phi) / 2.0) / (mass * length**2 / 3.0)
    return np.array([domega, omega])


class SwingUpPendulum(gym.Env):
    """PILCO's pendulum swing-up: rod of length 1 and mass 1, friction 0.01, g = 9.82,
    dt = 0.1, torque limit 2.5, start hanging down, goal upright (``phi = pi``).

    Observation ``[omega, phi]`` (``phi`` unwrapped) plus Gaussian measurement
    noise; reward ``-(1 - exp(-d^2 / (2 * 0.5^2)))`` with ``d`` the distance of the
    tip to the upright position. Episodes are truncated after ``horizon`` steps.
    """

    metadata = {"render_modes": []}

    def __init__(self, dt=0.1, horizon=40, u_max=2.5, obs_noise_std=0.01, init_std=0.1, substeps=10):
        self.dt, self.horizon, self.u_max = dt, horizon, u_max
        self.obs_noise_std, self.init_std, self.substeps = obs_noise_std, init_std, substeps
        self.action_space = spaces.Box(-u_max, u_max, shape=(1,), dtype=np.float64)
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float64)
        self._state = np.zeros(2)
        self._t = 0

    def _obs(self):
        return self._state + self.obs_noise_std * self.np_random.standard_normal(2)

    @staticmethod
    def tip_cost(phi, width=0.5):
        d2 = 2.0 * (1.0 + np.cos(phi))  # |tip - upright|^2 for length 1
        return 1.0 - np.exp(-d2 / (2 * width**2))

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._state = self.init_std * self.np_random.standard_normal(2)
        self._t = 0
        return self._obs(), {}

    def step(self, action):
        u = float(np.clip(np.asarray(action, dtype=float).reshape(-1)[0], -self.u_max, self.u_max))
        h = self.dt / self.substeps
        x = self._state
        for _ in range(self.substeps):  # RK4, zero-order hold on u
            k1 = pendulum_dynamics(x, u)
            k2 = pendulum_dynamics(x + h / 2 * k1, u)
            k3 = pendulum_dynamics(x + h / 2 * k2, u)
            k4 = pendulum_dynamics(x + h * k3, u)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        self._state = x
        self._t += 1
        reward = -self.tip_cost(x[1])
        return self._obs(), float(reward), False, self._t >= self.horizon, {"state": x.copy()}


gym.register(id=ENV_ID, entry_point=SwingUpPendulum)


class GymPlant(SteppedPlant):
    """A Gymnasium environment as a mixtune :class:`~mixtune.plants.Plant`.

    The action is the plant input ``u`` (a 1-element array); the measured output
    ``y`` is ``output(obs)``: an index into the observation (default 0) or a
    callable. An episode that terminates ends the run (the rest holds the last
    values, ``Trajectory.terminated`` is set); every ``identify``/``run`` resets.

    Parameters
    ----------
    env : gymnasium.Env or str
        An environment or a registered id.
    output : int or callable
    seed : int
        Seed of the first ``reset``; each later episode continues the env's generator.
    """

    def __init__(self, env, output=0, seed=None):
        self.env = gym.make(env) if isinstance(env, str) else env
        self.output = output
        self.seed = seed
        self._first = True
        self.observations: list = []

    def _y(self, obs):
        self.observations.append(np.asarray(obs, dtype=float))
        if self.output is None:
            return np.asarray(obs, dtype=float).reshape(-1)
        return self.output(obs) if callable(self.output) else np.asarray(obs, dtype=float).reshape(-1)[self.output]

    def identify(self, u) -> np.ndarray:
        if self.output is None:
            raise MixtuneError("this plant measures its whole state (output=None): an open-loop identification "
                               "needs one output; give a simulator as the model, or set output to an index")
        return super().identify(u)

    def run(self, policy, theta, L: int, reference=1.0) -> Trajectory:
        """A closed-loop run; with ``output=None`` the policy sees the whole observation and
        ``Trajectory.y`` is ``L x n`` (the observation at a termination is kept, then held)."""
        if self.output is not None:
            return super().run(policy, theta, L, reference)
        theta = _one_theta(policy, theta)
        L = int(L)
        r = reference_signal(reference, L)
        obs = self.reset()
        y, u = np.zeros((L, obs.size)), np.zeros(L)
        state = policy.initial_state((1,))
        terminated = False
        for t in range(L):
            y[t] = obs
            if terminated:
                u[t] = u[t - 1]
                continue
            ut, state = policy.step(theta, obs[None, :], r[t], state)
            u[t] = float(np.asarray(ut).reshape(-1)[0])
            if t < L - 1:
                nxt, _, terminated, _, _ = self.env.step(np.array([u[t]], dtype=np.float64))
                obs = self._y(nxt)
                if not np.all(np.isfinite(obs)):
                    raise MixtuneError(f"the environment returned a non-finite observation {obs.tolist()}")
        return Trajectory(y=y, u=u, x=y.copy(), r=r, terminated=bool(terminated))

    def reset(self) -> float:
        obs, _ = self.env.reset(seed=self.seed if self._first else None)
        self._first = False
        self.observations = []
        return self._y(obs)

    def step(self, u: float):
        obs, _, term, _, _ = self.env.step(np.array([u], dtype=np.float64))
        return None if term else self._y(obs)
