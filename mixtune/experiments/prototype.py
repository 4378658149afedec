"""Reproduction of the prototypical example, Sec. 5.3.1 (Figs. 5.3-5.5).

Each run draws independent data for every strategy (model-based, mixed-1..3,
model-free), fuses them with every GP design, and scores the resulting
``theta*`` by its exact expected cost on the true plant.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field

import numpy as np
from scipy import optimize, stats

from ..closed_loop import stability_interval
from ..fusion import LOG_DESIGN, THESIS_DESIGN, GPDesign
from ..plants import make_plant
from ..problem import TuningProblem
from ..strategies import make_strategy, strategy_names
from ..study import Study
from ..sysid import ARX
from .._files import claimed
from .sweep import run_sweep
from ..errors import MixtuneError

__all__ = ["PrototypeConfig", "DESIGNS", "run_prototype", "true_optimum", "summarise"]

#: GP designs compared in every run; ``thesis`` is the thesis's plain design.
DESIGNS = {
    "thesis": THESIS_DESIGN,
    "log": LOG_DESIGN,
    "log-model-prior": GPDesign(warp="log", prior_mean="model", mf_variance="mean"),
}
DEFAULT_DESIGN = "log"


@dataclass
class PrototypeConfig:
    runs: int = 20
    seed: int = 0
    n_mc: int = 1000
    grid_points: int = 6
    na: int = 10
    nb: int = 10
    mb_noise: str = "exact"
    noise_variance: float = 0.01
    designs: dict = field(default_factory=lambda: dict(DESIGNS))

    def problem(self) -> TuningProblem:
        if self.grid_points < 2:
            raise MixtuneError(f"grid_points={self.grid_points} must be >= 2")
        if self.runs < 1:
            raise MixtuneError(f"runs={self.runs} must be >= 1")
        return TuningProblem(
            n_mc=self.n_mc,
            grid=np.round(np.linspace(0.0, 0.5, self.grid_points), 10),
            estimator=ARX(na=self.na, nb=self.nb, nk=1, kernel="tc"),
            mb_noise=self.mb_noise,
        )


def true_optimum(problem: TuningProblem, noise_variance: float = 0.01) -> tuple[float, float]:
    """Best theta in ``Theta`` and its exact expected cost on the true plant."""
    plant = make_plant("prototype", noise_variance=noise_variance)
    f = lambda th: float(plant.expected_return(problem.policy, [th], problem.spec)[0])
    grid = np.linspace(*problem.bounds, 501)
    vals = plant.expected_return(problem.policy, grid, problem.spec)
    i = int(np.argmin(vals))
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
    res = optimize.minimize_scalar(f, bounds=(lo, hi), method="bounded", options={"xatol": 1e-6})
    return float(res.x), float(res.fun)


def _one_run(task):
    """One independent run: every strategy x every design. Picklable for Dask."""
    config, index, seed_seq, keep_curves = task
    problem = config.problem()
    names = strategy_names(problem) + ["auto"]
    true_plant = make_plant("prototype", noise_variance=config.noise_variance)
    out = {"theta_star": {}, "true_cost": {}, "in_band": {}, "curves": {}, "split": {}}
    for name, child in zip(names, seed_seq.spawn(len(names))):
        plant_ss, strat_ss = child.spawn(2)
        plant = make_plant("prototype", noise_variance=config.noise_variance, random_state=np.random.default_rng(plant_ss))
        strategy = make_strategy(name, problem, seed=strat_ss)
        study = Study.simulated(strategy)
        study.optimize(plant, progress=False)
        history = study.history()
        out["split"][name] = [sum(r.n_samples for r in history if r.kind == "identify"),
                              sum(r.kind == "query" for r in history)]
        for dname, design in config.designs.items():
            # auto recommends by its own surrogate, whatever the thesis's fusion design
            rec = strategy.recommend(history, None if name == "auto" else design)
            gp, data = rec.surrogate, rec.evidence
            th = float(rec.theta_star[0])
            out["theta_star"].setdefault(dname, {})[name] = th
            j = float(true_plant.expected_return(problem.policy, [th], problem.spec)[0])
            out["true_cost"].setdefault(dname, {})[name] = j
            out["in_band"].setdefault(dname, {})[name] = bool(rec.band[0] <= j <= rec.band[1])
            if keep_curves:
                grid = np.linspace(*problem.bounds, 201)
                m, v = gp.predict(grid[:, None], warped=True)
                out["curves"].setdefault(dname, {})[name] = {
                    "theta": grid.tolist(),
                    "mean": m.tolist(),
                    "std": np.sqrt(np.maximum(v, 0)).tolist(),
                    "warp": design.warp,
                    "mb_theta": [] if data.mb is None else data.mb.theta[:, 0].tolist(),
                    "mb_mean": [] if data.mb is None else data.mb.mean.tolist(),
                    "mb_std": [] if data.mb is None else np.sqrt(data.mb.var).tolist(),
                    "mf_theta": [float(e.theta[0]) for e in data.mf],
                    "mf_mean": [e.mean for e in data.mf],
                    "mf_std": [float(np.sqrt(e.var_mean)) for e in data.mf],
                    "theta_star": th,
                }
    return out


def summarise(true_cost: dict, j_opt: float) -> dict:
    """Median, IQR and median regret of the true cost, per strategy."""
    out = {}
    for name, vals in true_cost.items():
        v = np.asarray(vals)
        q1, q3 = np.percentile(v, [25, 75])
        out[name] = {"median": float(np.median(v)), "iqr": float(q3 - q1), "median_regret": float(np.median(v) - j_opt),
                     "mean": float(np.mean(v)), "max": float(np.max(v))}
    return out


def seed_claims(true_cost: dict) -> dict:
    """One-sided tests of the thesis's two claims on the true costs of theta*.

    1. Model-free has the larger spread: Mann-Whitney U on absolute deviations
       from the median, model-free greater than each other strategy.
    2. The best mixed strategy (lowest median) beats model-based and model-free:
       Mann-Whitney U, mixed less than each.
    """
    def absdev(v):
        v = np.asarray(v)
        return np.abs(v - np.median(v))

    mf = true_cost["model-free"]
    spread = {
        name: float(stats.mannwhitneyu(absdev(mf), absdev(v), alternative="greater").pvalue)
        for name, v in true_cost.items() if name != "model-free"
    }
    mixed = [n for n in true_cost if n.startswith("mixed-")]
    best = min(mixed, key=lambda n: np.median(true_cost[n])) if mixed else None
    beats = {}
    if best is not None:
        for other in ("model-based", "model-free"):
            beats[other] = float(stats.mannwhitneyu(true_cost[best], true_cost[other], alternative="less").pvalue)
    return {"model_free_larger_spread_p": spread, "best_mixed": best, "best_mixed_beats_p": beats}


def run_prototype(config: PrototypeConfig, out_dir=None, *, workers: int = 1, scheduler: str | None = None) -> dict:
    """Run the sweep, write ``results.json`` and the figures to ``out_dir``; return the results.

    ``out_dir``: a folder, an entered :class:`~mixtune._files.OutputDir`, or None for a new
    ``out/prototype[-N]``. The config is validated before the folder is claimed.
    """
    config.problem()._check()
    with claimed(out_dir, "out/prototype") as out:
        return _run_prototype(config, out, workers, scheduler)


def _run_prototype(config, out, workers, scheduler):
    problem = config.problem()
    seqs = np.random.SeedSequence(config.seed).spawn(config.runs)
    tasks = [(config, i, s, i == 0) for i, s in enumerate(seqs)]
    t0 = time.perf_counter()
    runs = run_sweep(_one_run, tasks, workers=workers, scheduler=scheduler, description="prototype runs")
    wall = time.perf_counter() - t0
    theta_opt, j_opt = true_optimum(problem, config.noise_variance)
    plant = make_plant("prototype", noise_variance=config.noise_variance)
    curve_theta = np.linspace(-0.4, 0.6, 201)
    curve = plant.expected_return(problem.policy, curve_theta, problem.spec)
    interval = stability_interval(plant.num, plant.den, problem.policy, -2, 2)
    names = strategy_names(problem) + ["auto"]
    by_design = {}
    for dname in config.designs:
        strategies = {}
        for name in names:
            # the split each run used (auto's adapts): the median over the runs
            n_mb, k = np.median([r["split"][name] for r in runs], axis=0)
            strategies[name] = {
                "n_mb": int(n_mb),
                "n_queries": int(k),
                "theta_star": [r["theta_star"][dname][name] for r in runs],
                "true_cost": [r["true_cost"][dname][name] for r in runs],
                # the share of runs whose 95 % band held the true cost
                "band_coverage": float(np.mean([r["in_band"][dname][name] for r in runs])),
            }
        tc = {n: s["true_cost"] for n, s in strategies.items()}
        by_design[dname] = {"design": asdict(config.designs[dname]), "strategies": strategies,
                            "summary": summarise(tc, j_opt), "claims": seed_claims(tc)}
    results = {
        "experiment": "prototype",
        "settings": {
            "N_tot": problem.n_total, "T": problem.spec.T, "L": problem.spec.L, "sigma2": config.noise_variance,
            "n_mc": config.n_mc, "runs": config.runs, "seed": config.seed, "grid": problem.grid.tolist(),
            "bounds": list(problem.bounds), "model": f"ARX(na={config.na}, nb={config.nb}, nk=1), TC kernel",
            "policy": "u_t = theta (u_{t-1} + r_t - y_t)", "mb_noise": config.mb_noise, "design": DEFAULT_DESIGN,
            "workers": workers, "wall_time_s": wall,
        },
        "theta_opt": theta_opt,
        "j_opt": j_opt,
        "stability_interval": [list(map(float, iv)) for iv in interval],
        "true_cost_curve": {"theta": curve_theta.tolist(), "cost": curve.tolist()},
        "strategies": by_design[DEFAULT_DESIGN if DEFAULT_DESIGN in by_design else next(iter(by_design))]["strategies"],
        "designs": by_design,
        "example_run": runs[0]["curves"],
    }
    out.write("results.json", json.dumps(results, indent=1))
    from .figures import prototype_figures

    prototype_figures(results, out)
    return results | {"out_dir": str(out.path)}
