"""When the model is wrong: every strategy on plants whose identified model is
biased, at ``N_tot = 200``, ``L = 50``, policy (5.38), ``Theta = [0, 0.5]``.

Cases (``CASES``):

``prototype``
    Plant (5.37), ARX(10,10) TC model: the model is right.
``arx22``
    Plant (5.37) identified with ARX(2,2), ``nk = 1``: the model is biased.
``saturation``
    The plant receives ``clip(u, -0.3, 0.3)`` in identification (white noise of
    std 0.3) and in closed loop; the model is linear. No closed-form cost: the
    true cost is a common-random-numbers Monte Carlo mean on a dense grid.
``drift``
    The plant's gain is 1.3 times larger in the queries than when it was
    identified (a warmed-up actuator): the model was right, the plant moved.

Each run gives every strategy its own data; ``theta*`` is scored by its true
cost, and every query by whether its true cost exceeds the cost limit
(``2 x`` the true cost of the open loop ``theta = 0``).
"""

from __future__ import annotations

import functools
import json
import time
from dataclasses import dataclass, replace

import numpy as np
from scipy import optimize, stats

from .._files import claimed
from ..acquisition import Safety
from ..errors import MixtuneError
from ..plants import PROTOTYPE_A, PROTOTYPE_B, DriftingPlant, HammersteinPlant, LTIPlant, Saturation
from ..problem import TuningProblem
from ..strategies import BOPlant, FixedSplit, SafeOpt, SafeOptions, SafeSequential
from ..study.study import simulate
from ..sysid import ARX
from .sweep import run_streams, run_sweep

__all__ = ["CASES", "MismatchConfig", "run_mismatch", "STRATEGIES"]

NOISE = 0.01
LIMIT_FACTOR = 2.0


@dataclass(frozen=True)
class Case:
    name: str
    description: str
    na: int = 10
    nb: int = 10
    input_std: float = 1.0

    def plant(self, random_state=None) -> LTIPlant:
        if self.name == "saturation":
            return HammersteinPlant(PROTOTYPE_B, PROTOTYPE_A, self.actuator, NOISE, random_state)
        if self.name == "drift":
            return DriftingPlant(PROTOTYPE_B, PROTOTYPE_A, 1.3, NOISE, random_state)
        return LTIPlant(PROTOTYPE_B, PROTOTYPE_A, NOISE, random_state)

    @property
    def actuator(self):
        """The actuator's limits, for strategies told them (``*-limits``); ``None`` if it has none."""
        return Saturation(-0.3, 0.3) if self.name == "saturation" else None

    def problem(self, n_mc: int = 1000) -> TuningProblem:
        return TuningProblem(estimator=ARX(na=self.na, nb=self.nb, nk=1, kernel="tc"), input_std=self.input_std, n_mc=n_mc)


CASES = {
    "prototype": Case("prototype", "plant (5.37), ARX(10,10) TC: the model is right"),
    "arx22": Case("arx22", "plant (5.37) identified with ARX(2,2): a biased model", na=2, nb=2),
    "saturation": Case("saturation", "actuator clip(u, -0.3, 0.3), identified with std 0.3, linear ARX(10,10)",
                       input_std=0.3),
    "drift": Case("drift", "plant gain x1.3 in the queries after identification", ),
}

#: Strategies compared in every run.
STRATEGIES = ("model-based", "model-based-dense", "model-free", "bo-plant", "mixed-1", "mixed-2", "mixed-3", "auto",
              "auto-fixed", "auto-density", "auto-total", "auto-cost", "safeopt")
#: More variants of ``auto`` for ablations (``--strategies``): LogEI, other splits.
VARIANTS = ("auto-logei", "auto-n100", "auto-n150", "auto-n100-logei", "auto-check", "auto-adaptive", "auto-sim",
            "auto-own", "auto-linear", "auto-weighed", "auto-kg", "auto-weighed-kg", "auto-grown", "auto-floored", "auto-guarded", "auto-noreference", "auto-declared",
            "auto-noisecorrected", "auto-pooled")
#: Strategies told the actuator's limits (``TuningProblem.actuator``): only for a case with an actuator.
LIMITS = ("model-based-limits", "model-based-dense-limits", "auto-limits")
#: the order that gives each strategy its random streams (a variant added later goes last, so that
#: the others keep theirs)
_ORDER = STRATEGIES + VARIANTS[:-5] + LIMITS + VARIANTS[-5:]


#: ``auto`` and its ablations: ``name -> (N_mb or None for the default, SafeOptions keywords)``.
AUTO_VARIANTS = {
    "auto": (None, {}),
    "auto-density": (None, {"acquisition": "model-density"}),
    "auto-adaptive": (None, {"split": "adaptive"}),
    "auto-fixed": (None, {"split": "fixed"}),
    "auto-own": (None, {"query_variance": "own"}),  # each query's variance its own estimate (5.36) alone
    "auto-total": (None, {"guard": "total"}),  # the safe set judged by the acquisition's GP
    "auto-linear": (None, {"find_limits": False}),  # no search for an input nonlinearity
    "auto-cost": (None, {"check": "cost"}),  # the model judged by the queries' costs alone
    "auto-sim": (None, {"check_noise": "residual"}),  # the outputs judged with the in-sample residual as noise
    "auto-check": (None, {"selection": "check"}),
    # a rejected model's veto weighed against the plant GP, and only a query that tested the model confirms it
    "auto-weighed": (None, {"trust": "weighed", "confirm": "tested"}),
    # as auto-weighed, the guard's veto weighed by its Bayes factor against the plant GP on the queries
    "auto-guarded": (None, {"trust": "guarded", "confirm": "tested"}),
    # no veto of a misfitting model's safe set by the flexible reference of the same records
    "auto-noreference": (None, {"reference_veto": False}),
    # the declared model kept when it misses its data (no flexible reference in its place), the noise
    # taken for white and no gain correction
    "auto-declared": (None, {"reference_model": False, "coloured_noise": False, "gain_correction": False}),
    # the models run with the noise the queries show where their outputs are quieter than the model's noise
    "auto-noisecorrected": (None, {"noise_correction": True}),
    # once the queries confirm the model, it is identified again from their records too
    "auto-pooled": (None, {"pool_queries": True}),
    "auto-grown": (None, {"trust": "weighed"}),  # the weighed veto alone
    # each query's variance (5.36) floored by the identified model's run-to-run spread, not replaced by it
    "auto-floored": (None, {"query_variance": "model"}),
    "auto-kg": (None, {"acquisition": "kg"}),  # queries where an answer lowers theta*'s predicted cost most
    "auto-weighed-kg": (None, {"trust": "weighed", "confirm": "tested", "acquisition": "kg"}),
    "auto-logei": (None, {"acquisition": "logei", "split": "fixed"}),
    "auto-n100": (100, {"split": "fixed"}),
    "auto-n150": (150, {"split": "fixed"}),
    "auto-n100-logei": (100, {"acquisition": "logei", "split": "fixed"}),
}


@dataclass
class MismatchConfig:
    case: str = "prototype"
    runs: int = 200
    seed: int = 0
    n_mc: int = 1000
    strategies: tuple = STRATEGIES
    #: drive every study through a study file, the store opened and the strategy built again for every
    #: ask and every tell, as ``mixtune study ask/tell`` do (:func:`~mixtune.study.study.simulate`)
    through_store: bool = False

    def check(self) -> "MismatchConfig":
        if self.case not in CASES:
            raise MixtuneError(f"unknown case {self.case!r}; choose from {', '.join(CASES)}")
        if self.runs < 1:
            raise MixtuneError(f"runs={self.runs} must be >= 1")
        bad = [s for s in self.strategies if s not in STRATEGIES + VARIANTS + LIMITS]
        if bad:
            raise MixtuneError(f"unknown strategies {bad}; choose from {', '.join(STRATEGIES + VARIANTS + LIMITS)}")
        told = [s for s in self.strategies if s in LIMITS]
        if told and CASES[self.case].actuator is None:
            raise MixtuneError(f"{', '.join(told)} declare the actuator's limits, and case {self.case!r} has none; "
                               "use them with --case saturation")
        return self


class TrueCost:
    """The case's true expected cost of any theta: exact for LTI plants, else a
    common-random-numbers Monte Carlo mean on a dense grid, linearly interpolated."""

    def __init__(self, case: Case, problem: TuningProblem, n_grid: int = 501, n_runs: int = 4000):
        self.plant = case.plant()
        self.problem = problem
        self.grid = np.linspace(*problem.bounds, n_grid)
        if isinstance(self.plant, HammersteinPlant):
            self.values, self.se = self.plant.monte_carlo_return(problem.policy, self.grid, problem.spec, n_runs, seed=12345)
            self.exact = False
        else:
            self.values = self.plant.expected_return(problem.policy, self.grid, problem.spec)
            self.se = np.zeros_like(self.values)
            self.exact = True

    def __call__(self, theta) -> np.ndarray:
        th = np.asarray(theta, dtype=float).reshape(-1)
        if self.exact:
            return self.plant.expected_return(self.problem.policy, th, self.problem.spec)
        return np.interp(th, self.grid, self.values)

    def optimum(self) -> tuple[float, float]:
        i = int(np.argmin(self.values))
        if not self.exact:
            return float(self.grid[i]), float(self.values[i])
        lo, hi = self.grid[max(i - 1, 0)], self.grid[min(i + 1, self.grid.size - 1)]
        res = optimize.minimize_scalar(lambda t: float(self([t])[0]), bounds=(lo, hi), method="bounded",
                                       options={"xatol": 1e-7})
        return float(res.x), float(res.fun)


def cost_limit(case: Case, problem: TuningProblem) -> float:
    """``LIMIT_FACTOR`` x the true cost of the open loop ``theta = 0`` (what the user declares safe)."""
    plant = case.plant()
    if isinstance(plant, HammersteinPlant):
        j0 = float(plant.monte_carlo_return(problem.policy, [0.0], problem.spec, 4000, seed=12345)[0][0])
    else:
        j0 = float(plant.expected_return(problem.policy, [0.0], problem.spec)[0])
    return LIMIT_FACTOR * j0


def _strategy(name: str, problem: TuningProblem, limit: float, seed, actuator=None):
    if name in LIMITS:  # told the actuator's limits: identified from, and simulated behind, them
        problem = replace(problem, actuator=actuator, mb_noise="none")
        name = name[: -len("-limits")]
    dense = replace(problem, grid=np.linspace(*problem.bounds, 101))
    safety = Safety(safe_theta=(0.0,), limit=limit)
    if name == "model-based":
        return FixedSplit(problem, 0, seed=seed)
    if name == "model-based-dense":
        return FixedSplit(dense, 0, seed=seed)
    if name == "model-free":
        return FixedSplit(problem, problem.max_queries, 0, seed=seed)
    if name == "bo-plant":
        return BOPlant(problem, seed=seed)
    if name == "safeopt":
        return SafeOpt(problem, safety=safety, seed=seed)
    if name.startswith("mixed-"):
        return FixedSplit(problem, int(name[6:]), seed=seed)
    if name in AUTO_VARIANTS:
        n_mb, options = AUTO_VARIANTS[name]
        return SafeSequential(problem, n_mb=n_mb, options=SafeOptions(**options), safety=safety, seed=seed, name=name)
    raise MixtuneError(f"unknown strategy {name!r}")  # pragma: no cover - checked by MismatchConfig


def _one_run(task):
    config, index, seed_seq, keep = task
    case = CASES[config.case]
    problem = case.problem(config.n_mc)
    limit = cost_limit(case, problem)
    out = {"theta_star": {}, "true_cost": {}, "queries": {}, "unsafe_queries": {}, "surrogate": {}, "limits": {},
           "band": {}}
    children = dict(zip(_ORDER, seed_seq.spawn(len(_ORDER))))
    for name in config.strategies:
        # streams by the name's place in _ORDER, whichever strategies run: a run of a few of them
        # reproduces theirs in a run of all; a variant of auto runs on auto's (paired comparison)
        plant_ss, strat_ss = run_streams(children, name)
        plant = case.plant(np.random.default_rng(plant_ss))
        factory = functools.partial(_strategy, name, problem, limit, strat_ss, case.actuator)
        rec, history = simulate(factory, plant, through_store=config.through_store)
        q = [float(r.theta[0]) for r in history if r.kind == "query"]
        out["theta_star"][name] = float(rec.theta_star[0])
        out["band"][name] = [float(rec.band[0]), float(rec.band[1])]
        out["queries"][name] = q
        out["surrogate"][name] = rec.surrogate_name or "data"
        out["limits"][name] = rec.input_limits  # actuator limits found (find_limits)
        if keep and name == "auto":
            out["example"] = _example(rec, problem, q)
    return out


def _example(rec, problem, queries) -> dict:
    """What the figure of one run shows: both sources, the prediction, the discrepancy, the safe set."""
    safe = rec.safe_set
    sur = rec.surrogate
    th = safe.theta
    m, v = sur.predict_log(th)
    disc = sur.discrepancy(th)
    mb = rec.evidence.mb
    return {"theta": th[:, 0].tolist(), "pred_log_mean": m.tolist(), "pred_log_sd": np.sqrt(v).tolist(),
            "discrepancy": None if disc is None else disc.tolist(),
            "mb_mean": None if mb is None else mb.mean.tolist(),
            "safe": safe.mask.tolist(), "exceed_fraction": safe.exceed_fraction.tolist(),
            "unstable_fraction": safe.unstable_fraction.tolist(), "limit": safe.limit,
            "queries": queries, "mf_mean": [e.mean for e in rec.evidence.mf],
            "theta_star": float(rec.theta_star[0]), "surrogate": rec.surrogate_name,
            "trust": rec.trust}


def regret_summary(regret: np.ndarray) -> dict:
    """Median, IQR, p90, mean and max of per-run regrets."""
    q1, med, q3, p90 = np.percentile(regret, [25, 50, 75, 90])
    return {"median": float(med), "iqr": float(q3 - q1), "p90": float(p90), "mean": float(np.mean(regret)),
            "max": float(np.max(regret))}


def run_mismatch(config: MismatchConfig, out_dir=None, *, workers: int = 1, scheduler: str | None = None) -> dict:
    """Run one case; write ``results.json`` and the PNGs; return the results (with ``out_dir``)."""
    config.check()
    with claimed(out_dir, f"out/mismatch-{config.case}") as out:
        return _run(config, out, workers, scheduler)


def _run(config, out, workers, scheduler):
    case = CASES[config.case]
    problem = case.problem(config.n_mc)
    seqs = np.random.SeedSequence([config.seed, list(CASES).index(config.case)]).spawn(config.runs)
    tasks = [(config, i, s, i == 0) for i, s in enumerate(seqs)]
    t0 = time.perf_counter()
    runs = run_sweep(_one_run, tasks, workers=workers, scheduler=scheduler, description=f"mismatch {config.case}")
    wall = time.perf_counter() - t0
    true = TrueCost(case, problem)
    theta_opt, j_opt = true.optimum()
    limit = cost_limit(case, problem)
    strategies = {}
    for name in config.strategies:
        ts = np.array([r["theta_star"][name] for r in runs])
        jc = true(ts)
        unsafe = [int(np.sum(true(r["queries"][name]) > limit)) if r["queries"][name] else 0 for r in runs]
        regret = jc / j_opt - 1.0
        surrogates = [r["surrogate"][name] for r in runs]
        bands = np.array([r["band"][name] for r in runs])
        strategies[name] = {"theta_star": ts.tolist(), "true_cost": jc.tolist(), "regret": regret.tolist(),
                            "summary": regret_summary(regret), "band": bands.tolist(),
                            "band_coverage": float(np.mean((bands[:, 0] <= jc) & (jc <= bands[:, 1]))),
                            "unsafe_queries": int(np.sum(unsafe)),
                            "runs_with_unsafe_query": int(np.sum(np.array(unsafe) > 0)),
                            "queries": [r["queries"][name] for r in runs],
                            "surrogates": {s: surrogates.count(s) for s in sorted(set(surrogates))},
                            "limits_found": [r["limits"][name] for r in runs]}
    mixed = [n for n in strategies if n.startswith("mixed-")]
    best_mixed = min(mixed, key=lambda n: strategies[n]["summary"]["median"]) if mixed else None
    tests = {}
    if "auto" in strategies:
        a = np.array(strategies["auto"]["regret"])
        for name in strategies:
            if name != "auto":
                b = np.array(strategies[name]["regret"])
                tests[name] = float(stats.mannwhitneyu(a, b, alternative="less").pvalue)
    results = {
        "experiment": "mismatch", "case": case.name, "description": case.description,
        "settings": {"N_tot": problem.n_total, "L": problem.spec.L, "T": problem.spec.T, "sigma2": NOISE,
                     "runs": config.runs, "seed": config.seed, "n_mc": config.n_mc,
                     "model": f"ARX(na={case.na}, nb={case.nb}, nk=1), TC kernel", "input_std": case.input_std,
                     "cost_limit": limit, "through_store": config.through_store, "workers": workers,
                     "wall_time_s": wall},
        "theta_opt": theta_opt, "j_opt": j_opt,
        "true_cost": {"theta": true.grid.tolist(), "cost": np.asarray(true.values).tolist(),
                      "exact": true.exact, "max_standard_error": float(np.max(true.se))},
        "strategies": strategies, "best_mixed": best_mixed,
        "auto_less_than_p": tests, "example_run": runs[0].get("example"),
    }
    out.write("results.json", json.dumps(results, indent=1))
    mismatch_figures(results, out)
    return results | {"out_dir": str(out.path)}


def mismatch_figures(results: dict, out) -> None:
    """``regret.png`` (boxplots) and ``example.png`` (one run of ``auto``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt


    names = list(results["strategies"])
    fig, ax = plt.subplots(figsize=(9, 4))
    data = [np.maximum(results["strategies"][n]["regret"], 1e-6) for n in names]
    ax.boxplot(data, whis=(10, 90), showfliers=True)
    ax.set_xticks(range(1, len(names) + 1), names, rotation=30, ha="right")
    ax.set_yscale("log")
    ax.set_ylabel("regret J(theta*)/J_opt - 1 (floored at 1e-6)")
    ax.set_title(f"{results['case']}: {results['description']} ({results['settings']['runs']} runs; whiskers p10-p90)",
                 fontsize=9)
    fig.tight_layout()
    out.figure(fig, "regret.png", dpi=110)
    plt.close(fig)

    ex = results.get("example_run")
    if not ex:
        return
    th = np.array(ex["theta"])
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 7), sharex=True, gridspec_kw={"height_ratios": [3, 1.4]})
    tc = results["true_cost"]
    a1.semilogy(tc["theta"], tc["cost"], "k-", lw=1, label="true plant cost")
    if ex["mb_mean"] is not None:
        a1.semilogy(th, ex["mb_mean"], "C0--", label="model-based (Monte Carlo mean)")
    m, sd = np.array(ex["pred_log_mean"]), np.array(ex["pred_log_sd"])
    a1.semilogy(th, np.exp(m), "C1-", label=f"predicted plant cost ({ex['surrogate']})")
    a1.fill_between(th, np.exp(m - 1.96 * sd), np.exp(m + 1.96 * sd), color="C1", alpha=0.2)
    a1.axhline(ex["limit"], color="r", lw=0.8, ls=":", label="cost limit")
    safe = np.array(ex["safe"])
    lo, hi = a1.get_ylim()
    a1.fill_between(th, lo, hi, where=safe, color="g", alpha=0.08, step="mid", label="safe set (final)")
    for i, (q, j) in enumerate(zip(ex["queries"], ex["mf_mean"]), 1):
        a1.plot(q, j, "o", color="C3")
        a1.annotate(str(i), (q, j), textcoords="offset points", xytext=(4, 4), fontsize=9, color="C3")
    a1.axvline(ex["theta_star"], color="C2", lw=1, label="theta*")
    a1.set_ylim(max(lo, 1.0), min(hi, 1e6))
    a1.set_ylabel("cost (log scale)")
    a1.legend(fontsize=7, loc="upper left")
    a1.set_title(f"{results['case']}: one run of auto (queries numbered in order)", fontsize=10)
    if ex["discrepancy"] is not None:
        a2.plot(th, ex["discrepancy"], "C4-", label="learned discrepancy log J_plant - log J_model")
    true_mb = np.interp(th, tc["theta"], np.log(tc["cost"])) - (np.log(ex["mb_mean"]) if ex["mb_mean"] else 0)
    a2.plot(th, true_mb, "k:", lw=1, label="true discrepancy")
    a2.plot(th, ex["exceed_fraction"], "C5-", lw=0.8, label="models over the limit (fraction)")
    a2.plot(th, ex["unstable_fraction"], "C7--", lw=0.8, label="asymptotically unstable models (fraction)")
    a2.set_ylim(-3, 3)
    a2.set_xlabel("theta")
    a2.legend(fontsize=7)
    fig.tight_layout()
    out.figure(fig, "example.png", dpi=110)
    plt.close(fig)
