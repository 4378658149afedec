"""A cart-pole with a continuous force input (Gymnasium), its linearisation, and LQR gains.

The classic equations (Barto, Sutton & Anderson 1983; Gymnasium's ``CartPole-v1``
constants) with cart and pole friction (Florian 2007), Euler steps of
``tau = 0.02`` s. The cart friction's ``sgn(x_dot)`` is smoothed to
``tanh(x_dot / 0.01)`` so that the model can be linearised at rest. The
observation is the state plus seeded Gaussian sensor noise. A fall
(``|theta| > 12 deg`` or ``|x| > 2.4 m``) ends the episode with the stated
penalty ``fall_penalty``; otherwise the episode is truncated after
``max_steps``. The reward is ``-(x^2 + theta^2 + r_force * F^2)`` per step.

A design model is the same class with other parameters (e.g. a pole 30 %
short): :meth:`CartPoleEnv.linearize` gives its discrete-time ``(A, B)`` at the
upright equilibrium and :func:`lqr_gain` the state feedback ``u = -K x`` of LQR
weights ``theta`` (log10 of the diagonal of ``Q``; ``R = 1``).
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from scipy import linalg

from .errors import MixtuneError

__all__ = ["CartPoleParams", "CartPoleEnv", "lqr_gain"]


@dataclass(frozen=True)
class CartPoleParams:
    gravity: float = 9.8
    cart_mass: float = 1.0
    pole_mass: float = 0.1
    half_length: float = 0.5  # metres, the pole's centre of mass
    cart_friction: float = 5e-4  # Coulomb, N (smoothed)
    pole_friction: float = 2e-6  # N m s
    tau: float = 0.02
    friction_smoothing: float = 0.01

    def __post_init__(self):
        for k in ("gravity", "cart_mass", "pole_mass", "half_length", "tau", "friction_smoothing"):
            if not getattr(self, k) > 0:
                raise MixtuneError(f"cart-pole {k}={getattr(self, k)} must be positive")
        if self.cart_friction < 0 or self.pole_friction < 0:
            raise MixtuneError("cart-pole friction coefficients must be >= 0")


def _derivatives(p: CartPoleParams, s: np.ndarray, force) -> np.ndarray:
    """``d/dt (x, x_dot, theta, theta_dot)``; ``s`` has the state on its last axis."""
    x_dot, th, th_dot = s[..., 1], s[..., 2], s[..., 3]
    m = p.cart_mass + p.pole_mass
    ml = p.pole_mass * p.half_length
    sin, cos = np.sin(th), np.cos(th)
    temp = (force + ml * th_dot**2 * sin - p.cart_friction * np.tanh(x_dot / p.friction_smoothing)) / m
    th_acc = (p.gravity * sin - cos * temp - p.pole_friction * th_dot / ml) / (
        p.half_length * (4.0 / 3.0 - p.pole_mass * cos**2 / m))
    x_acc = temp - ml * th_acc * cos / m
    return np.stack([x_dot, x_acc, th_dot, th_acc], axis=-1)


class CartPoleEnv(gym.Env):
    """Continuous-force cart-pole; ``action`` is the force in ``[-max_force, max_force]`` N."""

    metadata = {"render_modes": []}

    def __init__(self, params: CartPoleParams | None = None, sensor_noise: float = 0.01, max_force: float = 10.0,
                 max_steps: int = 200, fall_penalty: float = 100.0, r_force: float = 0.01, init_spread: float = 0.05):
        self.params = CartPoleParams() if params is None else params
        if sensor_noise < 0 or max_force <= 0 or max_steps < 1 or fall_penalty < 0:
            raise MixtuneError("sensor_noise >= 0, max_force > 0, max_steps >= 1 and fall_penalty >= 0 are required")
        self.sensor_noise, self.max_force, self.max_steps = float(sensor_noise), float(max_force), int(max_steps)
        self.fall_penalty, self.r_force, self.init_spread = float(fall_penalty), float(r_force), float(init_spread)
        self.theta_limit, self.x_limit = 12 * 2 * np.pi / 360, 2.4
        high = np.array([self.x_limit * 2, np.finfo(np.float32).max, self.theta_limit * 2, np.finfo(np.float32).max],
                        dtype=np.float32)
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)
        self.action_space = spaces.Box(-self.max_force, self.max_force, shape=(1,), dtype=np.float32)
        self.state = np.zeros(4)
        self._t = 0

    def _observe(self) -> np.ndarray:
        noise = self.sensor_noise * self.np_random.standard_normal(4)
        return np.clip(self.state + noise, self.observation_space.low, self.observation_space.high).astype(np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.state = self.np_random.uniform(-self.init_spread, self.init_spread, 4)
        self._t = 0
        return self._observe(), {}

    def step(self, action):
        f = float(np.clip(np.asarray(action, dtype=float).reshape(-1)[0], -self.max_force, self.max_force))
        self.state = self.state + self.params.tau * _derivatives(self.params, self.state, f)
        self._t += 1
        x, th = self.state[0], self.state[2]
        fallen = bool(abs(x) > self.x_limit or abs(th) > self.theta_limit)
        reward = -(x**2 + th**2 + self.r_force * f**2) - (self.fall_penalty if fallen else 0.0)
        return self._observe(), float(reward), fallen, self._t >= self.max_steps, {}

    def linearize(self) -> tuple[np.ndarray, np.ndarray]:
        """Discrete-time ``(A, B)`` of the Euler step at the upright rest ``x = 0``, ``F = 0``."""
        p = self.params
        m = p.cart_mass + p.pole_mass
        ml = p.pole_mass * p.half_length
        d = p.half_length * (4.0 / 3.0 - p.pole_mass / m)
        dtemp_dv, dtemp_df = -p.cart_friction / (p.friction_smoothing * m), 1.0 / m
        dth = np.array([0.0, -dtemp_dv / d, p.gravity / d, -p.pole_friction / (ml * d)])  # d th_acc / d s
        dth_f = -dtemp_df / d
        dx = np.array([0.0, dtemp_dv, 0.0, 0.0]) - ml / m * dth
        dx_f = dtemp_df - ml / m * dth_f
        ac = np.array([[0, 1, 0, 0], dx, [0, 0, 0, 1], dth], dtype=float)
        bc = np.array([0.0, dx_f, 0.0, dth_f])[:, None]
        return np.eye(4) + p.tau * ac, p.tau * bc


def lqr_gain(A, B, theta, r: float = 1.0) -> np.ndarray:
    """LQR state feedback ``u = -K x`` for weights ``Q = diag(10 ** theta)``, ``R = r``.

    ``theta`` holds ``log10`` of the diagonal of ``Q`` (one entry per state), or
    fewer entries to weight the first states (the rest get weight 1).
    Solves the discrete algebraic Riccati equation (scipy).
    """
    A, B = np.atleast_2d(np.asarray(A, dtype=float)), np.asarray(B, dtype=float).reshape(np.shape(A)[0], -1)
    th = np.asarray(theta, dtype=float).ravel()
    n = A.shape[0]
    if th.size > n or not np.all(np.isfinite(th)):
        raise MixtuneError(f"theta must hold at most {n} finite log10 weights, got {th.tolist()}")
    q = np.ones(n)
    q[: th.size] = 10.0**th
    R = np.atleast_2d(float(r))
    try:
        P = linalg.solve_discrete_are(A, B, np.diag(q), R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise MixtuneError(f"no stabilising LQR solution for theta = {th.tolist()} ({exc}); is (A, B) stabilisable?") from None
    return np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
