"""PI (d = 2) and PID (d = 3) on the prototype plant: model-based only, BO on the plant only, ``auto``.

Issue 10's first experiment: the velocity-form PI / PID of :mod:`mixtune.policies` on plant
(5.37) with output noise 0.01, ``N_tot = 200``, ``L = 50``, theta in a box that holds the open
loop ``theta = 0`` (the declared safe point; cost limit 2 x J(0)). The true optimum is found on
the true plant by a dense Sobol set and L-BFGS-B from its best points; the true cost is exact.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass

import numpy as np
from scipy import optimize, stats
from scipy.stats import qmc

from .._files import claimed
from ..acquisition import Safety
from ..costs import ReturnSpec
from ..errors import MixtuneError
from ..plants import PROTOTYPE_A, PROTOTYPE_B, LTIPlant
from ..policies import PI, PID, Policy
from ..strategies import BOPlant, FixedSplit, SafeSequential, Setting
from ..study import Study
from .mismatch import regret_summary
from .sweep import run_sweep

__all__ = ["TASKS", "STRATEGIES", "ControllersConfig", "run_controllers", "true_optimum"]

NOISE = 0.01
LIMIT_FACTOR = 2.0


@dataclass(frozen=True)
class Task:
    name: str
    description: str
    policy: Policy
    box: tuple

    @property
    def d(self) -> int:
        return len(self.box)

    def sobol(self, n: int, seed: int) -> np.ndarray:
        lo, hi = np.array(self.box, dtype=float).T
        return qmc.scale(qmc.Sobol(self.d, seed=seed).random(n), lo, hi)

    def setting(self, n_mc: int = 1000) -> Setting:
        # model-based points: a Sobol design of 2^(4 + d) points (64 for PI, 128 for PID)
        return Setting(policy=self.policy, bounds=self.box, grid=self.sobol(2 ** (4 + self.d), 1), n_mc=n_mc)


TASKS = {
    "pi": Task("pi", "PI in velocity form, theta = (k_p, k_i)", PI(), ((-0.2, 0.2), (0.0, 0.2))),
    "pid": Task("pid", "PID in velocity form, theta = (k_p, k_i, k_d)", PID(), ((-0.5, 0.2), (0.0, 0.3), (0.0, 1.0))),
}
STRATEGIES = ("model-based", "bo-plant", "auto")
SPEC = ReturnSpec(T=10, L=50)


def _true_plant(random_state=None) -> LTIPlant:
    return LTIPlant(PROTOTYPE_B, PROTOTYPE_A, NOISE, random_state)


def true_cost(task: Task, theta) -> np.ndarray:
    return _true_plant().expected_return(task.policy, np.atleast_2d(theta), SPEC)


def true_optimum(task: Task) -> tuple[np.ndarray, float]:
    """Dense Sobol search (2^14 points) on the true plant, then L-BFGS-B from its best 8 points."""
    pts = task.sobol(2**14, 7)
    j = true_cost(task, pts)
    best_theta, best_j = pts[np.argmin(j)], float(j.min())
    for i in np.argsort(j)[:8]:
        res = optimize.minimize(lambda t: float(true_cost(task, t)[0]), pts[i], method="L-BFGS-B", bounds=task.box)
        if res.fun < best_j:
            best_theta, best_j = res.x, float(res.fun)
    return np.asarray(best_theta), best_j


def cost_limit(task: Task) -> float:
    return LIMIT_FACTOR * float(true_cost(task, np.zeros(task.d))[0])


@dataclass
class ControllersConfig:
    task: str = "pi"
    runs: int = 100
    seed: int = 0
    n_mc: int = 1000
    strategies: tuple = STRATEGIES

    def check(self) -> "ControllersConfig":
        if self.task not in TASKS:
            raise MixtuneError(f"unknown task {self.task!r}; choose from {', '.join(TASKS)}")
        if self.runs < 1:
            raise MixtuneError(f"runs={self.runs} must be >= 1")
        bad = [s for s in self.strategies if s not in STRATEGIES]
        if bad:
            raise MixtuneError(f"unknown strategies {bad}; choose from {', '.join(STRATEGIES)}")
        return self


def _strategy(name, setting, task, limit, seed):
    if name == "model-based":
        return FixedSplit(setting, 0, seed=seed)
    if name == "bo-plant":
        return BOPlant(setting, seed=seed)
    return SafeSequential(setting, safety=Safety(safe_theta=tuple([0.0] * task.d), limit=limit), seed=seed)


def _one_run(item):
    config, index, seed_seq = item
    task = TASKS[config.task]
    setting = task.setting(config.n_mc)
    limit = cost_limit(task)
    out = {"theta_star": {}, "queries": {}}
    for name, child in zip(config.strategies, seed_seq.spawn(len(config.strategies))):
        plant_ss, strat_ss = child.spawn(2)
        with Study.simulated(_strategy(name, setting, task, limit, strat_ss)) as study:
            rec = study.optimize(_true_plant(np.random.default_rng(plant_ss)), progress=False)
            history = study.history()
        out["theta_star"][name] = np.asarray(rec.theta_star, dtype=float).tolist()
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
    t0 = time.perf_counter()
    runs = run_sweep(_one_run, [(config, i, s) for i, s in enumerate(seqs)], workers=workers, scheduler=scheduler,
                     description=f"controllers {config.task}")
    wall = time.perf_counter() - t0
    theta_opt, j_opt = true_optimum(task)
    limit = cost_limit(task)
    strategies, tests = {}, {}
    for name in config.strategies:
        ts = np.array([r["theta_star"][name] for r in runs])
        regret = true_cost(task, ts) / j_opt - 1.0
        unsafe = [int(np.sum(true_cost(task, q) > limit)) if q else 0 for q in (r["queries"][name] for r in runs)]
        strategies[name] = {"theta_star": ts.tolist(), "regret": regret.tolist(), "summary": regret_summary(regret),
                            "unsafe_queries": int(np.sum(unsafe)), "runs_with_unsafe_query": int(np.sum(np.array(unsafe) > 0)),
                            "queries": [r["queries"][name] for r in runs]}
    if "auto" in strategies:
        a = np.array(strategies["auto"]["regret"])
        tests = {n: float(stats.mannwhitneyu(a, np.array(s["regret"]), alternative="less").pvalue)
                 for n, s in strategies.items() if n != "auto"}
    results = {"experiment": "controllers", "task": task.name, "description": task.description,
               "settings": {"N_tot": 200, "L": SPEC.L, "T": SPEC.T, "sigma2": NOISE, "box": [list(b) for b in task.box],
                            "runs": config.runs, "seed": config.seed, "n_mc": config.n_mc, "cost_limit": limit,
                            "model_based_points": 2 ** (4 + task.d), "workers": workers, "wall_time_s": wall},
               "theta_opt": theta_opt.tolist(), "j_opt": j_opt, "strategies": strategies, "auto_less_than_p": tests}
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
           title=f"{task.name.upper()} on the prototype, {results['settings']['runs']} runs (whiskers p10-p90)")
    fig.tight_layout()
    out.figure(fig, "regret.png", dpi=110)
    plt.close(fig)
    if task.d != 2:
        return
    lo, hi = np.array(task.box).T
    g1, g2 = np.linspace(lo[0], hi[0], 121), np.linspace(lo[1], hi[1], 121)
    T1, T2 = np.meshgrid(g1, g2, indexing="ij")
    J = true_cost(task, np.column_stack([T1.ravel(), T2.ravel()])).reshape(T1.shape)
    fig, ax = plt.subplots(figsize=(7, 5.5))
    cs = ax.contourf(T1, T2, np.log10(np.minimum(J, 1e4)), levels=30, cmap="viridis")
    fig.colorbar(cs, label="log10 true cost (clipped at 1e4)")
    ax.contour(T1, T2, J, levels=[results["settings"]["cost_limit"]], colors="r", linewidths=1)
    colors = {"model-based": "C0", "bo-plant": "C1", "auto": "C3"}
    for name, s in results["strategies"].items():
        ts = np.array(s["theta_star"])
        ax.plot(ts[:, 0], ts[:, 1], ".", ms=3, color=colors.get(name, "k"), alpha=0.6, label=f"theta* of {name} (all runs)")
    q = np.array(results["strategies"].get("auto", {}).get("queries", [[]])[0] or np.zeros((0, 2)))
    if q.size:
        ax.plot(q[:, 0], q[:, 1], "s", mfc="none", color="w", ms=8, label="auto's queries, run 0")
        for i, p in enumerate(q, 1):
            ax.annotate(str(i), p, textcoords="offset points", xytext=(5, 5), color="w", fontsize=9)
    ax.plot(*results["theta_opt"], "*", color="yellow", ms=14, mec="k", label="true optimum")
    ax.plot(0, 0, "^", color="w", mec="k", label="safe theta (open loop)")
    ax.set(xlabel="k_p", ylabel="k_i", title="PI: true cost, the cost limit (red), theta* of every run")
    ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    out.figure(fig, "contour.png", dpi=110)
    plt.close(fig)
