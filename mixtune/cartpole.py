"""A cart-pole with a continuous force input (Gymnasium), its linearisation, and LQR gains.

The classic equations (Barto, Sutton & Anderson 1983; Gymnasium's ``CartPole-v1``
constants) with cart and pole friction (Florian 2007), Euler steps of
``tau = 0.02`` s. The cart friction's ``sgn(x_dot)`` is smoothed to
``tanh(x_dot / 0.01)`` so that the model can be linearised at rest. The
observation is the state plus seeded Gaussian sensor noise. A fall
(``|theta| > 12 deg`` or ``|x| > 2.4 m``) ends the episode with the stated
penalty ``fall_penalty`` (and an exact, noise-free observation of the fallen state); otherwise the episode is truncated after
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
from .errors import MixtuneError
from .policies import lqr_gain

__all__ = ["CartPoleParams", "CartPoleEnv", "CartPoleSimulator", "cartpole_cost", "FALL_COST", "lqr_gain"]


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


def _initial_state(init_state) -> np.ndarray:
    s = np.zeros(4) if init_state is None else np.asarray(init_state, dtype=float).reshape(-1)
    if s.shape != (4,) or not np.all(np.isfinite(s)):
        raise MixtuneError(f"init_state must be 4 finite numbers (x, x_dot, angle, angle_dot), got {init_state!r}")
    return s


class CartPoleEnv(gym.Env):
    """Continuous-force cart-pole; ``action`` is the force in ``[-max_force, max_force]`` N.

    An episode starts at ``init_state`` (default upright at rest) plus a uniform draw in
    ``+-init_spread`` per state (Gymnasium's ``CartPole`` starts at 0 +- 0.05).
    """

    metadata = {"render_modes": []}

    def __init__(self, params: CartPoleParams | None = None, sensor_noise: float = 0.01, max_force: float = 10.0,
                 max_steps: int = 200, fall_penalty: float = 100.0, r_force: float = 0.01, init_spread: float = 0.05,
                 init_state=None):
        self.params = CartPoleParams() if params is None else params
        if sensor_noise < 0 or max_force <= 0 or max_steps < 1 or fall_penalty < 0:
            raise MixtuneError("sensor_noise >= 0, max_force > 0, max_steps >= 1 and fall_penalty >= 0 are required")
        self.sensor_noise, self.max_force, self.max_steps = float(sensor_noise), float(max_force), int(max_steps)
        self.fall_penalty, self.r_force, self.init_spread = float(fall_penalty), float(r_force), float(init_spread)
        self.init_state = _initial_state(init_state)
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
        self.state = self.init_state + self.np_random.uniform(-self.init_spread, self.init_spread, 4)
        self._t = 0
        return self._observe(), {}

    def step(self, action):
        f = float(np.clip(np.asarray(action, dtype=float).reshape(-1)[0], -self.max_force, self.max_force))
        self.state = self.state + self.params.tau * _derivatives(self.params, self.state, f)
        self._t += 1
        x, th = self.state[0], self.state[2]
        fallen = bool(abs(x) > self.x_limit or abs(th) > self.theta_limit)
        reward = -(x**2 + th**2 + self.r_force * f**2) - (self.fall_penalty if fallen else 0.0)
        # the fall itself is reported exactly (a limit switch), the state otherwise through the noisy sensor
        obs = np.clip(self.state, self.observation_space.low, self.observation_space.high).astype(np.float32) \
            if fallen else self._observe()
        return obs, float(reward), fallen, self._t >= self.max_steps, {}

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


#: Stage cost of every step after a fall (the held, fallen state): a fall at the start of a
#: run costs about ``FALL_COST`` per step, against ~1e-3 per step of a balanced pole.
FALL_COST = 1.0
#: Weight of the force in the stage cost (as the environment's reward).
FORCE_WEIGHT = 0.01
_X_LIMIT, _THETA_LIMIT = 2.4, 12 * 2 * np.pi / 360


def _fallen(y) -> np.ndarray:
    return (np.abs(y[..., 0]) > _X_LIMIT) | (np.abs(y[..., 2]) > _THETA_LIMIT)


def cartpole_cost(y, u, r):
    """Stage cost of a measured cart-pole run (``y``: ``... x L x 4``): ``x^2 + theta^2 +
    0.01 F^2`` while the pole is up, :data:`FALL_COST` from the first fallen sample on."""
    y = np.asarray(y, dtype=float)
    fallen = np.maximum.accumulate(_fallen(y), axis=-1)
    return np.where(fallen, FALL_COST, y[..., 0] ** 2 + y[..., 2] ** 2 + FORCE_WEIGHT * np.asarray(u, float) ** 2)


class CartPoleSimulator:
    """The cart-pole as a vectorised simulator (:class:`mixtune.simulators.Simulator`).

    All sampled variants and thetas are stepped together with the same Euler steps,
    force limit, sensor noise and fall rule as :class:`CartPoleEnv`, and the returns
    are those of :func:`cartpole_cost` on the measured states. ``uncertainty`` maps
    parameter names to relative standard deviations (Gaussian, clipped at +-3 sd):
    e.g. ``{"half_length": 0.1}``. Each variant has its own parameters, initial state
    and sensor noise, common to every theta.
    """

    def __init__(self, params: CartPoleParams | None = None, uncertainty: dict | None = None, sensor_noise: float = 0.01,
                 max_force: float = 10.0, init_spread: float = 0.05, init_state=None):
        self.params = CartPoleParams() if params is None else params
        self.uncertainty = dict(uncertainty or {})
        bad = [k for k, v in self.uncertainty.items()
               if k not in CartPoleParams.__dataclass_fields__ or not (np.isfinite(v) and 0 <= v < 1 / 3)]
        if bad:
            raise MixtuneError(f"uncertainty of {bad}: give relative sds in [0, 1/3) of CartPoleParams fields")
        self.sensor_noise, self.max_force, self.init_spread = float(sensor_noise), float(max_force), float(init_spread)
        self.init_state = _initial_state(init_state)

    def _sampled(self, rng, n):
        p = {k: np.full((n, 1), float(getattr(self.params, k))) for k in CartPoleParams.__dataclass_fields__}
        for k, sd in self.uncertainty.items():
            p[k] = p[k] * (1.0 + sd * np.clip(rng.standard_normal((n, 1)), -3, 3))
        from types import SimpleNamespace

        return SimpleNamespace(**p)

    def returns(self, policy, theta, spec, reference, n_samples, seed):
        if not getattr(policy, "state_feedback", False):
            raise MixtuneError("the cart-pole simulator runs state feedback; use an LQRPolicy")
        rng = np.random.default_rng(int(seed))
        M, K, L = int(n_samples), theta.shape[0], spec.L
        p = self._sampled(rng, M)
        s0 = self.init_state + rng.uniform(-self.init_spread, self.init_spread, (M, 1, 4))
        s = np.broadcast_to(s0, (M, K, 4)).copy()
        gains = policy.gains(theta)
        costs = np.empty((M, K, L))
        down = np.zeros((M, K), bool)  # the true state has fallen: the run has ended, signals held
        counted = np.zeros((M, K), bool)  # the cost has seen a fallen measurement
        u = np.zeros((M, K))
        for t in range(L):
            noise = self.sensor_noise * rng.standard_normal((M, 1, 4))
            obs = np.where(down[..., None], s, s + noise)  # as the env: the fall itself is reported exactly
            counted |= _fallen(obs)
            u = np.where(down, u, -np.einsum("kn,mkn->mk", gains, obs))
            costs[..., t] = np.where(counted, FALL_COST, obs[..., 0] ** 2 + obs[..., 2] ** 2 + FORCE_WEIGHT * u**2)
            if t < L - 1:
                force = np.clip(u, -self.max_force, self.max_force)
                s = np.where(down[..., None], s, s + p.tau[..., None] * _derivatives(p, s, force))
                down |= _fallen(s)
        if spec.cost is not cartpole_cost:
            raise MixtuneError("the cart-pole simulator computes cartpole_cost; set the ReturnSpec's cost to it")
        return spec.returns(costs), ~down
