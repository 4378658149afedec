"""The Monte Carlo cost engine (5.34)-(5.35): time, how it grows, memory, and d = 1..3."""

from __future__ import annotations

import tracemalloc

import numpy as np
from threadpoolctl import threadpool_limits

from ..closed_loop import closed_loop_stable, simulate
from ..costs import ReturnSpec
from ..estimate import model_based_cost
from ..plants import make_plant
from ..policies import PI, PID, ThesisIntegrator
from ..problem import default_estimator
from . import Figure, timed

__all__ = ["run", "samples_of_the_prototype", "step_by_step_returns", "control_loop_returns", "scaling"]


def samples_of_the_prototype(m: int, seed: int = 0):
    """``m`` posterior samples of an ARX(10,10) TC model of the prototype (200 white-noise samples)."""
    rng = np.random.default_rng(seed)
    plant = make_plant("prototype", random_state=seed)
    u = rng.standard_normal(200)
    est = default_estimator().fit(u, plant.identify(u))
    return est.sample(m, random_state=seed + 1)


def step_by_step_returns(samples, policy, thetas, spec):
    """Peer: the same returns and stability through the generic step-by-step loop (plant lags and
    policy step each time step; an identity actuator forces that path) and the Schur-Cohn test."""
    num, den = samples.input_polynomials()
    traj = simulate(num, den, policy, thetas, spec.L, 1.0, actuator=lambda u: u)
    with np.errstate(over="ignore", invalid="ignore"):
        ret = spec.returns(spec.stage_costs(traj.y, traj.u, traj.r))
    return ret, closed_loop_stable(num, den, policy, thetas)


def control_loop_returns(samples, thetas, spec):
    """Peer: per model and theta, python-control's feedback + forced_response (the thesis's integrator)."""
    import control

    num, den = samples.input_polynomials()
    t = np.arange(spec.L)
    out = np.zeros((num.shape[0], len(thetas)))
    for i in range(num.shape[0]):
        m = max(num.shape[1], den.shape[1])
        g = control.tf(np.r_[num[i], np.zeros(m - num.shape[1])], np.r_[den[i], np.zeros(m - den.shape[1])], 1)
        for k, th in enumerate(np.ravel(thetas)):
            loop = control.feedback(g * control.tf([th, 0], [1, -th], 1), 1)
            _, y = control.forced_response(loop, T=t, U=np.ones(spec.L))
            out[i, k] = spec.returns((np.squeeze(y) - 1.0) ** 2)
    return out


def _engine_time(samples, policy, thetas, spec, repeat):
    return timed(lambda: model_based_cost(samples, policy, thetas, spec), repeat)


def scaling(samples, repeat=2):
    """Seconds for a base size and for 2x and 4x models, thetas and L (each alone)."""
    base = {"models": 500, "thetas": 51, "L": 50}
    rows = []
    for key in ("models", "thetas", "L"):
        for mult in (1, 2, 4):
            size = dict(base, **{key: base[key] * mult})
            sub = type(samples)(samples.parameters[: size["models"]], samples.orders, samples.noise_variance)
            spec = ReturnSpec(T=10, L=size["L"])
            t, _ = _engine_time(sub, ThesisIntegrator(), np.linspace(0, 0.5, size["thetas"]), spec, repeat)
            rows.append({"grown": key, "factor": mult, **size, "seconds": t})
    return rows


def run(full: bool = False) -> list[Figure]:
    b = "mc-engine"
    spec = ReturnSpec(T=10, L=50)
    samples = samples_of_the_prototype(2000)
    s1000 = type(samples)(samples.parameters[:1000], samples.orders, samples.noise_variance)
    thetas = np.linspace(0, 0.5, 51)
    out = []
    with threadpool_limits(1):
        model_based_cost(s1000, ThesisIntegrator(), thetas, spec)  # warm-up
        t_ours, mb = _engine_time(s1000, ThesisIntegrator(), thetas, spec, 5 if full else 3)
        t_step, (ret_step, st_step) = timed(lambda: step_by_step_returns(s1000, ThesisIntegrator(), thetas, spec), 2)
        n_ctrl = 20 if full else 3
        sub = type(samples)(samples.parameters[:n_ctrl], samples.orders, samples.noise_variance)
        t_ctrl, ret_ctrl = timed(lambda: control_loop_returns(sub, thetas, spec))
        t_ctrl *= 1000 / n_ctrl
        fin = np.abs(ret_step) < 1e100
        agree = float(np.max(np.abs(mb.returns[fin] - ret_step[fin]) / np.maximum(np.abs(ret_step[fin]), 1e-12)))
        agree_ctrl = float(np.max(np.abs(ret_ctrl - mb.returns[:n_ctrl]) / np.maximum(np.abs(ret_ctrl), 1e-12)))
        same_stability = bool(np.array_equal(1.0 - st_step.mean(axis=0), mb.unstable_fraction))
        out.append(Figure(b, "1000 models x 51 thetas x L=50, with the per-pair stability test", t_ours, "s",
                          "the step-by-step loop (plant and policy each step) + Schur-Cohn", t_step, t_step / t_ours, 0.05,
                          notes={"returns_relative_difference": agree, "same_unstable_fraction": same_stability}))
        out.append(Figure(b, "the same, peer python-control", t_ours, "s",
                          f"control.feedback + forced_response per model and theta ({n_ctrl} models timed, scaled to 1000)",
                          t_ctrl, t_ctrl / t_ours, notes={"returns_relative_difference": agree_ctrl}))
        rows = scaling(samples, repeat=3)
        for key in ("models", "thetas", "L"):
            r = [row for row in rows if row["grown"] == key]
            out.append(Figure(b, f"time at 4x {key} / time at 1x (linear: 4)", r[2]["seconds"] / r[0]["seconds"], "ratio",
                              notes={"rows": r}))
        # memory at 10 000 models x 201 thetas (full) or 2000 x 201 (quick), peak traced by numpy's allocator
        big = samples_of_the_prototype(10_000) if full else samples
        tracemalloc.start()
        t_big, _ = timed(lambda: model_based_cost(big, ThesisIntegrator(), np.linspace(0, 0.5, 201), spec))
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        m_big = big.parameters.shape[0]
        out.append(Figure(b, f"peak memory at {m_big} models x 201 thetas x L=50", peak / 2**20, "MiB",
                          "the returns alone (models x thetas doubles)", m_big * 201 * 8 / 2**20, None,
                          notes={"seconds_traced": t_big}))
        # d = 1, 2, 3: 1000 models x 256 theta points (a Sobol design of the box)
        from scipy.stats import qmc

        for d, policy, box in ((1, ThesisIntegrator(), ([0.0], [0.5])), (2, PI(), ([0.0, 0.0], [0.3, 0.3])),
                               (3, PID(), ([0.0, 0.0, 0.0], [0.3, 0.3, 0.1]))):
            pts = qmc.scale(qmc.Sobol(d, seed=0).random(256), *box)
            t_d, _ = _engine_time(s1000, policy, pts, spec, 2)
            out.append(Figure(b, f"1000 models x 256 points x L=50, d={d} ({type(policy).__name__})", t_d, "s"))
    return out
