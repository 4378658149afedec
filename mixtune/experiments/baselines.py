"""The thesis's chapter-4 baselines against the mixed approach on the prototype, same budget.

Strategies per run: ``pilco`` (Algorithm 1, NARX state, policy (5.38)),
``reinforce`` (Algorithm 2), ``bo-plant`` (BoTorch LogEI on the plant only) and
``mixed-best`` (the mixed strategy with ``k = max_queries // 2`` queries and the
log-warped fusion GP, the best design of the prototype study). All are scored
by the exact expected cost of their ``theta*``.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass

import numpy as np

from ..baselines import bo_on_plant, reinforce
from ..baselines.pilco import PilcoPendulumConfig, pilco_narx, pilco_pendulum
from ..plants import BudgetedPlant, make_plant
from ..problem import TuningProblem
from ..strategies import make_strategy
from ..study import Study
from .prototype import summarise, true_optimum
from .figures import pyplot
from .._files import claimed
from .sweep import run_sweep
from ..errors import MixtuneError

__all__ = ["BaselinesConfig", "run_baselines", "run_pilco_pendulum"]

NAMES = ("pilco", "reinforce", "bo-plant", "mixed-best")


@dataclass
class BaselinesConfig:
    runs: int = 20
    seed: int = 0
    budget: int = 200
    n_mc: int = 1000
    curve_runs: int = 20
    curve_budget: int = 2000


def _one_run(task):
    config, seed_seq = task
    problem = TuningProblem(n_total=config.budget, n_mc=config.n_mc)
    truth = make_plant("prototype")
    out = {}
    for name, child in zip(NAMES, seed_seq.spawn(len(NAMES))):
        plant_ss, strat_ss = child.spawn(2)
        plant = make_plant("prototype", random_state=np.random.default_rng(plant_ss))
        rng = np.random.default_rng(strat_ss)
        oracle = BudgetedPlant(plant, config.budget)
        if name == "pilco":
            th = pilco_narx(oracle, problem, random_state=rng).theta_star[0]
        elif name == "reinforce":
            th = reinforce(oracle, problem, random_state=rng).theta_star[0]
        elif name == "bo-plant":
            th = bo_on_plant(oracle, problem, random_state=rng).theta_star[0]
        else:
            k = max(1, problem.max_queries // 2)
            study = Study.simulated(make_strategy(f"mixed-{k}", problem, seed=strat_ss))
            th = study.optimize(oracle, progress=False).theta_star[0]
        out[name] = (float(th), float(truth.expected_return(problem.policy, [th], problem.spec)[0]))
    return out


def _curve_run(task):
    config, seed_seq = task
    problem = TuningProblem(n_total=config.curve_budget)
    truth = make_plant("prototype")
    a, b = seed_seq.spawn(2)
    oracle = BudgetedPlant(make_plant("prototype", random_state=np.random.default_rng(a)), config.curve_budget)
    res = reinforce(oracle, problem, random_state=np.random.default_rng(b))
    mus = [h[2] for h in res.history]
    return truth.expected_return(problem.policy, mus, problem.spec).tolist()


def run_baselines(config: BaselinesConfig, out_dir=None, *, workers: int = 1, scheduler: str | None = None) -> dict:
    """Run the baselines; ``out_dir`` as in :func:`~mixtune.experiments.prototype.run_prototype`."""
    problem = TuningProblem(n_total=config.budget, n_mc=config.n_mc)  # validates the budget
    if problem.max_queries < 1:
        raise MixtuneError(f"--budget {config.budget} allows no query of L={problem.spec.L}; use at least {problem.spec.L}")
    if config.curve_runs and config.curve_budget < problem.spec.L:
        raise MixtuneError(f"--curve-budget {config.curve_budget} allows no query of L={problem.spec.L}; use at least "
                           f"{problem.spec.L}, or --curve-runs 0 to skip the learning curve")
    if config.runs < 1:
        raise MixtuneError(f"--runs {config.runs} must be >= 1")
    with claimed(out_dir, "out/baselines") as out:
        return _run_baselines(config, problem, out, workers, scheduler)


def _run_baselines(config, problem, out, workers, scheduler):
    ss_runs, ss_curve = np.random.SeedSequence(config.seed).spawn(2)
    t0 = time.perf_counter()
    runs = run_sweep(_one_run, [(config, s) for s in ss_runs.spawn(config.runs)], workers=workers,
                     scheduler=scheduler, description="baseline runs")
    curves = run_sweep(_curve_run, [(config, s) for s in ss_curve.spawn(config.curve_runs)], workers=workers,
                       scheduler=scheduler, description="REINFORCE learning curves") if config.curve_runs else []
    wall = time.perf_counter() - t0
    theta_opt, j_opt = true_optimum(problem)
    strategies = {n: {"theta_star": [r[n][0] for r in runs], "true_cost": [r[n][1] for r in runs]} for n in NAMES}
    tc = {n: s["true_cost"] for n, s in strategies.items()}
    results = {
        "experiment": "baselines",
        "settings": {"N_tot": config.budget, "T": 10, "L": 50, "sigma2": 0.01, "n_mc": config.n_mc, "runs": config.runs,
                     "seed": config.seed, "mixed_best": f"mixed-{max(1, problem.max_queries // 2)} with the log-warped fusion GP",
                     "curve_budget": config.curve_budget, "curve_runs": config.curve_runs, "wall_time_s": wall},
        "theta_opt": theta_opt,
        "j_opt": j_opt,
        "strategies": strategies,
        "summary": summarise(tc, j_opt),
        "mixed_best_beats_p": _mixed_vs_each(tc),
        "reinforce_learning_curve": {"median_true_cost": np.median(curves, axis=0).tolist() if curves else [],
                                     "q25": np.percentile(curves, 25, axis=0).tolist() if curves else [],
                                     "q75": np.percentile(curves, 75, axis=0).tolist() if curves else []},
    }
    out.write("results.json", json.dumps(results, indent=1))
    _figures(results, out)
    return results | {"out_dir": str(out.path)}


def _mixed_vs_each(tc):
    from scipy import stats

    return {n: float(stats.mannwhitneyu(tc["mixed-best"], tc[n], alternative="less").pvalue) for n in tc if n != "mixed-best"}


def _figures(results, out):
    plt = pyplot()

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    strat = results["strategies"]
    axes[0].boxplot([strat[n]["true_cost"] for n in strat], tick_labels=list(strat))
    axes[0].axhline(results["j_opt"], color="r", ls="--", lw=1, label=f"J_opt = {results['j_opt']:.3f}")
    axes[0].set(yscale="log", ylabel="true expected cost of theta*",
                title=f"{results['settings']['runs']} runs, N_tot = {results['settings']['N_tot']}")
    axes[0].legend()
    axes[0].grid(alpha=0.3, which="both")
    curve = results["reinforce_learning_curve"]
    if curve["median_true_cost"]:
        q = np.arange(1, len(curve["median_true_cost"]) + 1)
        axes[1].plot(q, curve["median_true_cost"], label="median")
        axes[1].fill_between(q, curve["q25"], curve["q75"], alpha=0.3, label="IQR")
        axes[1].axhline(results["j_opt"], color="r", ls="--", lw=1)
        axes[1].set(yscale="log", xlabel="query", ylabel="true cost of the search mean",
                    title=f"REINFORCE learning curve, N_tot = {results['settings']['curve_budget']}")
        axes[1].legend()
        axes[1].grid(alpha=0.3, which="both")
    fig.tight_layout()
    out.figure(fig, "fig_baselines_boxplot.png", dpi=120)
    plt.close(fig)


def run_pilco_pendulum(seeds: int, out_dir=None, *, trials: int = 10, workers: int = 1, scheduler=None) -> dict:
    """PILCO swing-up over ``seeds`` seeds: learning curves (PNG) and the success rate."""
    if seeds < 1 or trials < 1:
        raise MixtuneError("--seeds and --trials must be >= 1")
    with claimed(out_dir, "out/pilco-pendulum") as out:
        return _run_pilco_pendulum(seeds, out, trials, workers, scheduler)


def _run_pilco_pendulum(seeds, out, trials, workers, scheduler):
    cfg = PilcoPendulumConfig(n_trials=trials)
    t0 = time.perf_counter()
    res = run_sweep(_pendulum_task, [(cfg, s) for s in range(seeds)], workers=workers, scheduler=scheduler,
                    description="PILCO pendulum seeds")
    ever = [r["first_success"] is not None for r in res]
    results = {"experiment": "pilco-pendulum", "settings": vars(cfg) | {"seeds": seeds},
               "success_rate": float(np.mean(ever)), "final_trial_success_rate": float(np.mean([r["success"][-1] for r in res])),
               "first_success": [r["first_success"] for r in res], "runs": res, "wall_time_s": time.perf_counter() - t0}
    out.write("results.json", json.dumps(results, indent=1))
    plt = pyplot()

    fig, ax = plt.subplots(figsize=(7, 4))
    for r in res:
        ax.plot(range(len(r["trial_cost"])), r["trial_cost"], "o-", alpha=0.7, label=f"seed {r['seed']}")
    ax.set(xlabel="trial (0 = random)", ylabel="true cost of the trial (sum of saturating costs)",
           title=f"PILCO swing-up: success rate {results['success_rate']:.0%} over {seeds} seeds")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    out.figure(fig, "fig_pilco_pendulum.png", dpi=120)
    plt.close(fig)
    return results | {"out_dir": str(out.path)}


def _pendulum_task(task):
    cfg, seed = task
    return pilco_pendulum(cfg, seed)
