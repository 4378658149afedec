"""Vector theta: PI (d = 2) and PID (d = 3) on the prototype plant, LQR weights (d = 2) on a cart-pole.

Model-based only, BO on the plant only and ``auto``, at an equal budget per strategy.

* ``pi`` / ``pid``: the velocity-form PI / PID of :mod:`mixtune.policies` on plant (5.37)
  with output noise 0.01, ``N_tot = 200``, ``L = 50``, theta in a box that holds the open loop
  ``theta = 0`` (the declared safe point; cost limit 2 x J(0)). The model is identified; the
  true cost is exact.
* ``cartpole``: LQR state feedback ``u = -K(theta) x`` on the nonlinear cart-pole
  (:mod:`mixtune.cartpole`), ``K`` from the linearisation of a design model whose pole is
  30 % short, ``theta = (log10 q_x, log10 q_angle)``. The model-based source is that design
  model as a simulator, with 10 % uncertainty on the pole length; the plant is the
  Gymnasium environment with the true pole. Every run starts with the pole tilted by
  0.1 rad. ``N_tot = 500`` samples (5 runs of 100 steps = 2 s), cost :func:`~mixtune.cartpole.cartpole_cost` with ``T = 20``. The safe
  point is ``Q = I`` (theta = 0), the cost limit 2 x the design model's cost there. The true
  cost is a Monte Carlo mean over 2000 episodes with common random numbers.

The true optimum is found on the true plant by a dense Sobol set and a local search
(L-BFGS-B, Nelder-Mead for the Monte Carlo cost) from its best points.
"""

from __future__ import annotations

import functools
import json
import time
from dataclasses import dataclass, replace

import numpy as np
from scipy import optimize, stats
from scipy.stats import qmc

from .._files import claimed
from ..acquisition import Safety
from ..costs import ReturnSpec
from ..errors import MixtuneError
from ..plants import PROTOTYPE_A, PROTOTYPE_B, LTIPlant
from ..policies import PI, PID, Policy
from ..problem import TuningProblem
from ..strategies import BOPlant, FixedSplit, SafeOpt, SafeOptions, SafeSequential, Simc
from ..study.study import simulate
from .mismatch import regret_summary
from .sweep import run_sweep

__all__ = ["TASKS", "STRATEGIES", "ControllersConfig", "run_controllers", "true_optimum", "true_cost"]

NOISE = 0.01
LIMIT_FACTOR = 2.0


@dataclass(frozen=True)
class Task:
    """PI / PID on the prototype plant (the base: a SISO loop with an identified model)."""

    name: str
    description: str
    policy: Policy
    box: tuple
    n_total: int = 200
    spec: ReturnSpec = ReturnSpec(T=10, L=50)
    labels: tuple = ("k_p", "k_i", "k_d")
    contour_points: int = 121  # per axis, of the true cost in contour.png

    @property
    def d(self) -> int:
        return len(self.box)

    @property
    def safe_theta(self) -> np.ndarray:
        return np.zeros(self.d)

    def sobol(self, n: int, seed: int) -> np.ndarray:
        lo, hi = np.array(self.box, dtype=float).T
        return qmc.scale(qmc.Sobol(self.d, seed=seed).random(n), lo, hi)

    def problem(self, n_mc: int = 1000) -> TuningProblem:
        # model-based points: a Sobol design of 2^(4 + d) points (64 for PI, 128 for PID)
        return TuningProblem(n_total=self.n_total, spec=self.spec, policy=self.policy, bounds=self.box,
                       grid=self.sobol(2 ** (4 + self.d), 1), n_mc=n_mc)

    def plant(self, random_state=None):
        return LTIPlant(PROTOTYPE_B, PROTOTYPE_A, NOISE, random_state)

    def true_cost(self, theta) -> np.ndarray:
        """Exact expected return on the true plant."""
        return self.plant().expected_return(self.policy, np.atleast_2d(theta), self.spec)

    #: standard error of :meth:`true_cost` (0: exact)
    true_cost_se = 0.0

    def local_search(self, f, x0):
        return optimize.minimize(f, x0, method="L-BFGS-B", bounds=self.box)


#: every cart-pole run starts from the same push: the pole tilted by 0.1 rad, at rest (a
#: reproducible test, as a step is for the prototype); only the sensor noise differs
START = {"init_state": (0.0, 0.0, 0.1, 0.0), "init_spread": 0.0}


@dataclass(frozen=True)
class CartPoleTask(Task):
    """LQR weights on the nonlinear cart-pole, the design model's pole 30 % short (a simulator)."""

    n_total: int = 500
    spec: ReturnSpec = None  # set in __post_init__: the cart-pole cost
    labels: tuple = ("log10 q_x", "log10 q_angle")
    contour_points: int = 31
    n_true: int = 2000

    def __post_init__(self):
        from ..cartpole import cartpole_cost

        if self.spec is None:
            object.__setattr__(self, "spec", ReturnSpec(T=20, L=100, cost=cartpole_cost))

    @staticmethod
    def design_params():
        from ..cartpole import CartPoleParams

        return CartPoleParams(half_length=0.35)  # the true pole: 0.5 m to its centre of mass

    def problem(self, n_mc: int = 200) -> TuningProblem:
        from ..cartpole import CartPoleSimulator

        sim = CartPoleSimulator(self.design_params(), uncertainty={"half_length": 0.1}, **START)
        return TuningProblem(n_total=self.n_total, spec=self.spec, policy=self.policy, bounds=self.box,
                       grid=self.sobol(2 ** (4 + self.d), 1), n_mc=n_mc, reference=0.0, simulator=sim)

    def plant(self, random_state=None):
        from ..cartpole import CartPoleEnv
        from ..envs import GymPlant

        seed = None if random_state is None else int(np.random.default_rng(random_state).integers(2**31))
        return GymPlant(CartPoleEnv(max_steps=10**9, **START), output=None, seed=seed)

    def true_cost(self, theta) -> np.ndarray:
        """Monte Carlo mean over ``n_true`` episodes of the true cart-pole (common random numbers)."""
        from ..cartpole import CartPoleSimulator
        from ..simulators import simulator_cost

        th = self.policy.check_theta(np.atleast_2d(theta))
        out = [simulator_cost(CartPoleSimulator(**START), self.policy, th[i : i + 256], self.spec,
                              np.zeros(self.spec.L), self.n_true, 12345).mean for i in range(0, th.shape[0], 256)]
        return np.concatenate(out)

    @property
    def true_cost_se(self) -> float:
        """Largest standard error of :meth:`true_cost` at the safe point and the optimum's neighbourhood."""
        from ..cartpole import CartPoleSimulator
        from ..simulators import simulator_cost

        mb = simulator_cost(CartPoleSimulator(**START), self.policy, self.safe_theta[None, :], self.spec,
                            np.zeros(self.spec.L), self.n_true, 12345)
        return float(np.sqrt(mb.var[0] / self.n_true))

    def local_search(self, f, x0):
        return optimize.minimize(f, x0, method="Nelder-Mead", bounds=self.box,
                                 options={"xatol": 1e-3, "fatol": 1e-6, "maxfev": 200})


def _cartpole_policy():
    from ..cartpole import CartPoleEnv
    from ..policies import LQRPolicy

    A, B = CartPoleEnv(CartPoleTask.design_params()).linearize()
    return LQRPolicy(A, B, index=(0, 2), state_names=("x", "x_dot", "angle", "angle_dot"))


TASKS = {
    "pi": Task("pi", "PI in velocity form, theta = (k_p, k_i)", PI(), ((-0.2, 0.2), (0.0, 0.2))),
    "pid": Task("pid", "PID in velocity form, theta = (k_p, k_i, k_d)", PID(), ((-0.5, 0.2), (0.0, 0.3), (0.0, 1.0))),
    "cartpole": CartPoleTask("cartpole", "LQR on the cart-pole, theta = (log10 q_x, log10 q_angle), design pole "
                             "30 % short", _cartpole_policy(), ((-2.0, 4.0), (-2.0, 4.0))),
}
STRATEGIES = ("model-based", "bo-plant", "auto", "auto-fixed", "safeopt", "simc")


def true_cost(task: Task, theta) -> np.ndarray:
    return task.true_cost(theta)


def true_optimum(task: Task) -> tuple[np.ndarray, float]:
    """Dense Sobol search on the true plant (2^14 points; 2^10 for a Monte Carlo cost), then a
    local search from its best 8 points."""
    pts = task.sobol(2**14 if task.true_cost_se == 0 else 2**10, 7)
    j = task.true_cost(pts)
    best_theta, best_j = pts[np.argmin(j)], float(j.min())
    for i in np.argsort(j)[:8]:
        res = task.local_search(lambda t: float(task.true_cost(t)[0]), pts[i])
        if res.fun < best_j:
            best_theta, best_j = res.x, float(res.fun)
    return np.asarray(best_theta), best_j


def cost_limit(task: Task) -> float:
    """2 x the cost at the safe point: on the true plant for PI / PID; for the cart-pole the
    design model's (what a user knows before the first query)."""
    if isinstance(task, CartPoleTask):
        s = task.problem()
        from ..simulators import simulator_cost

        mb = simulator_cost(s.simulator, task.policy, task.safe_theta[None, :], task.spec, s.reference_signal(), 2000, 1)
        return LIMIT_FACTOR * float(mb.mean[0])
    return LIMIT_FACTOR * float(task.true_cost(task.safe_theta)[0])


@dataclass
class ControllersConfig:
    task: str = "pi"
    runs: int = 100
    seed: int = 0
    #: sampled models (variants of the simulator) per run; ``None``: the task's default (1000 identified
    #: models for PI / PID, 200 simulator variants for the cart-pole)
    n_mc: int | None = None
    #: ``None``: all of :data:`STRATEGIES` (without ``auto-fixed`` for the cart-pole, where nothing
    #: is identified and it is ``auto``)
    strategies: tuple | None = None
    #: cost limit of the safe queries (set by :func:`run_controllers`)
    limit: float | None = None
    #: drive every study through a study file, the store opened and the strategy built again for every
    #: ask and every tell, as ``mixtune study ask/tell`` do (:func:`~mixtune.study.study.simulate`)
    through_store: bool = False

    def check(self) -> "ControllersConfig":
        if self.task not in TASKS:
            raise MixtuneError(f"unknown task {self.task!r}; choose from {', '.join(TASKS)}")
        cart = isinstance(TASKS[self.task], CartPoleTask)
        if self.n_mc is None:
            self.n_mc = 200 if cart else 1000
        if self.strategies is None:  # simc: a PI rule on an identified model
            pi = isinstance(TASKS[self.task].policy, PI) and not cart
            self.strategies = tuple(s for s in STRATEGIES if not (cart and s == "auto-fixed") and (pi or s != "simc"))
        if self.n_mc < 2:
            raise MixtuneError(f"n_mc={self.n_mc} must be >= 2")
        if self.runs < 1:
            raise MixtuneError(f"runs={self.runs} must be >= 1")
        bad = [s for s in self.strategies if s not in STRATEGIES]
        if bad:
            raise MixtuneError(f"unknown strategies {bad}; choose from {', '.join(STRATEGIES)}")
        return self


def _strategy(name, problem, task, limit, seed):
    if name == "model-based":
        return FixedSplit(problem, 0, seed=seed)
    if name == "bo-plant":
        return BOPlant(problem, seed=seed)
    if name == "safeopt":
        return SafeOpt(problem, safety=Safety(safe_theta=tuple(task.safe_theta), limit=limit), seed=seed)
    if name == "simc":
        return Simc(problem, seed=seed)
    options = SafeOptions(split="fixed" if name == "auto-fixed" else "adaptive")
    return SafeSequential(problem, options=options, safety=Safety(safe_theta=tuple(task.safe_theta), limit=limit),
                          seed=seed, name=name)


def predicted_example(config, index: int = 0, n: int = 41) -> dict:
    """Run ``auto`` of run ``index`` again (deterministic: the same theta* as in the sweep) and
    keep its predicted plant cost on an ``n x n`` grid of ``Theta`` (d = 2), with its queries."""
    task = TASKS[config.task]
    seed_seq = np.random.SeedSequence([config.seed, list(TASKS).index(config.task)]).spawn(config.runs)[index]
    child = seed_seq.spawn(len(config.strategies))[list(config.strategies).index("auto")]
    plant_ss, strat_ss = child.spawn(2)
    rec, history = simulate(functools.partial(_strategy, "auto", task.problem(config.n_mc), task, config.limit, strat_ss),
                            task.plant(np.random.default_rng(plant_ss)))
    lo, hi = np.array(task.box).T
    g1, g2 = np.meshgrid(np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n), indexing="ij")
    pred = rec.surrogate.predict_log(np.column_stack([g1.ravel(), g2.ravel()]))[0]
    return {"run": index, "surrogate": rec.surrogate_name, "grid_1": g1[:, 0].tolist(),
            "grid_2": g2[0].tolist(), "predicted_log_cost": pred.reshape(n, n).tolist(),
            "theta_star": rec.theta_star.tolist(),
            "queries": [r.theta.tolist() for r in history if r.kind == "query"]}


def _one_run(item):
    config, index, seed_seq = item
    task = TASKS[config.task]
    problem = task.problem(config.n_mc)
    limit = config.limit
    out = {"theta_star": {}, "queries": {}, "band": {}}
    for name, child in zip(config.strategies, seed_seq.spawn(len(config.strategies))):
        plant_ss, strat_ss = child.spawn(2)
        rec, history = simulate(functools.partial(_strategy, name, problem, task, limit, strat_ss),
                                task.plant(np.random.default_rng(plant_ss)), through_store=config.through_store)
        out["theta_star"][name] = np.asarray(rec.theta_star, dtype=float).tolist()
        out["band"][name] = [float(rec.band[0]), float(rec.band[1])]
        out["queries"][name] = [np.asarray(r.theta, dtype=float).tolist() for r in history if r.kind == "query"]
    return out


def run_controllers(config: ControllersConfig, out_dir=None, *, workers: int = 1, scheduler: str | None = None) -> dict:
    """Run one task; write ``results.json``, ``regret.png`` and (d = 2) ``contour.png``."""
    config.check()
    with claimed(out_dir, f"out/controllers-{config.task}") as out:
        return _run(config, out, workers, scheduler)


def _run(config, out, workers, scheduler):
    task = TASKS[config.task]
    seqs = np.random.SeedSequence([config.seed, list(TASKS).index(config.task)]).spawn(config.runs)
    limit = cost_limit(task)
    config = replace(config, limit=limit)
    t0 = time.perf_counter()
    runs = run_sweep(_one_run, [(config, i, s) for i, s in enumerate(seqs)], workers=workers, scheduler=scheduler,
                     description=f"controllers {config.task}")
    wall = time.perf_counter() - t0
    theta_opt, j_opt = true_optimum(task)
    strategies, tests = {}, {}
    for name in config.strategies:
        ts = np.array([r["theta_star"][name] for r in runs])
        jc = true_cost(task, ts)
        regret = jc / j_opt - 1.0
        bands = np.array([r["band"][name] for r in runs])
        qs = [r["queries"][name] for r in runs]
        flat = np.array([q for run in qs for q in run]).reshape(-1, task.d)
        over = true_cost(task, flat) > limit if flat.size else np.zeros(0, bool)
        unsafe = [int(c.sum()) for c in np.split(over, np.cumsum([len(q) for q in qs])[:-1])]
        strategies[name] = {"theta_star": ts.tolist(), "regret": regret.tolist(), "summary": regret_summary(regret),
                            "band": bands.tolist(),
                            "band_coverage": float(np.mean((bands[:, 0] <= jc) & (jc <= bands[:, 1]))),
                            "unsafe_queries": int(np.sum(unsafe)), "runs_with_unsafe_query": int(np.sum(np.array(unsafe) > 0)),
                            "queries": [r["queries"][name] for r in runs]}
    if "auto" in strategies:
        a = np.array(strategies["auto"]["regret"])
        tests = {n: float(stats.mannwhitneyu(a, np.array(s["regret"]), alternative="less").pvalue)
                 for n, s in strategies.items() if n != "auto"}
    results = {"experiment": "controllers", "task": task.name, "description": task.description,
               "settings": {"N_tot": task.n_total, "L": task.spec.L, "T": task.spec.T,
                            "sigma2": None if isinstance(task, CartPoleTask) else NOISE, "box": [list(b) for b in task.box],
                            "true_cost_standard_error": task.true_cost_se,
                            "runs": config.runs, "seed": config.seed, "n_mc": config.n_mc, "cost_limit": limit,
                            "through_store": config.through_store,
                            "model_based_points": 2 ** (4 + task.d), "workers": workers, "wall_time_s": wall},
               "theta_opt": theta_opt.tolist(), "j_opt": j_opt, "strategies": strategies, "auto_less_than_p": tests}
    if task.d == 2 and "auto" in config.strategies:
        results["example"] = predicted_example(config)
    out.write("results.json", json.dumps(results, indent=1))
    _figures(results, task, out)
    return results | {"out_dir": str(out.path)}


def _figures(results, task, out):
    from .figures import pyplot

    plt = pyplot()
    names = list(results["strategies"])
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.boxplot([np.maximum(results["strategies"][n]["regret"], 1e-6) for n in names], whis=(10, 90))
    ax.set_xticks(range(1, len(names) + 1), names)
    ax.set(yscale="log", ylabel="regret J(theta*)/J_opt - 1 (floored at 1e-6)",
           title=f"{task.name}: {results['settings']['runs']} runs (whiskers p10-p90)")
    fig.tight_layout()
    out.figure(fig, "regret.png", dpi=110)
    plt.close(fig)
    if task.d != 2:
        return
    lo, hi = np.array(task.box).T
    g1, g2 = (np.linspace(lo[i], hi[i], task.contour_points) for i in range(2))
    T1, T2 = np.meshgrid(g1, g2, indexing="ij")
    J = true_cost(task, np.column_stack([T1.ravel(), T2.ravel()])).reshape(T1.shape)
    ex = results.get("example")
    fig, axes = plt.subplots(1, 2 if ex else 1, figsize=(13 if ex else 7, 6.5), squeeze=False)
    ax = axes[0, 0]
    levels = np.linspace(np.log10(J.min()), np.log10(min(J.max(), 1e4)), 30)
    cs = ax.contourf(T1, T2, np.log10(np.minimum(J, 1e4)), levels=levels, cmap="viridis")
    fig.colorbar(cs, ax=ax, label="log10 true cost (clipped at 1e4)")
    ax.contour(T1, T2, J, levels=[results["settings"]["cost_limit"]], colors="r", linewidths=1)
    colors = {"model-based": "C0", "bo-plant": "C1", "auto": "C3", "auto-fixed": "C4", "safeopt": "C5", "simc": "C6"}
    for name, s in results["strategies"].items():
        ts = np.array(s["theta_star"])
        ax.plot(ts[:, 0], ts[:, 1], ".", ms=3, color=colors.get(name, "k"), alpha=0.6, label=f"theta* of {name} (all runs)")
    q = np.array(results["strategies"].get("auto", {}).get("queries", [[]])[0] or np.zeros((0, 2)))
    if q.size:
        ax.plot(q[:, 0], q[:, 1], "s", mfc="none", color="w", ms=8, label="auto's queries, run 0")
        for i, p in enumerate(q, 1):
            ax.annotate(str(i), p, textcoords="offset points", xytext=(5, 5), color="w", fontsize=9)
    ax.plot(*results["theta_opt"], "*", color="yellow", ms=14, mec="k", label="true optimum")
    ax.plot(*task.safe_theta, "^", color="w", mec="k", label="safe theta")
    ax.set(xlabel=task.labels[0], ylabel=task.labels[1],
           title=f"{task.name}: true cost, the cost limit (red), theta* of every run")
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=3, facecolor="0.8")  # below: the optimum stays visible
    if ex:
        bx = axes[0, 1]
        P = np.asarray(ex["predicted_log_cost"]) / np.log(10)
        cs = bx.contourf(ex["grid_1"], ex["grid_2"], np.clip(P, levels[0], levels[-1]).T, levels=levels, cmap="viridis")
        fig.colorbar(cs, ax=bx, label="log10 predicted plant cost")
        bx.contour(ex["grid_1"], ex["grid_2"], P.T, levels=[np.log10(results["settings"]["cost_limit"])], colors="r",
                   linewidths=1)
        q = np.array(ex["queries"]).reshape(-1, 2)
        bx.plot(q[:, 0], q[:, 1], "s", mfc="none", color="w", ms=8, label="queries, in order")
        for i, p in enumerate(q, 1):
            bx.annotate(str(i), p, textcoords="offset points", xytext=(5, 5), color="w", fontsize=9)
        bx.plot(*ex["theta_star"], "o", color="C3", mec="w", ms=8, label="theta*")
        bx.plot(*results["theta_opt"], "*", color="yellow", ms=14, mec="k", label="true optimum")
        bx.set(xlabel=task.labels[0], ylabel=task.labels[1],
               title=f"auto, run {ex['run']}: predicted plant cost ({ex['surrogate']}), limit (red)")
        bx.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=3, facecolor="0.8")
    fig.tight_layout()
    out.figure(fig, "contour.png", dpi=110)
    plt.close(fig)
