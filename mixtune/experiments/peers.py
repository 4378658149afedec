"""Budget curves: each strategy against what a control engineer would use instead, at several
budgets, and the plant samples each needs to reach a regret of 1 %.

``mixtune reproduce peers --task TASK --runs R --budgets 100,200,400,800,1600`` runs, at every
budget ``N_tot`` and for every run, each strategy that applies to the task:

``auto``, ``model-based`` (the model alone), ``model-free`` (uniform queries), ``bo`` (BO on the
plant, :class:`~mixtune.strategies.BOPlant`), ``safeopt`` (:class:`~mixtune.strategies.SafeOpt`,
with the safe seed and cost limit ``auto`` gets), ``simc`` (the SIMC rule on the model
identified with the whole budget) and ``relay`` (a relay experiment, the Ziegler-Nichols PI of
its limit cycle and one query of it; its hysteresis twice the output noise's sd, which an
engineer knows of the sensor); the two rules on PI tasks only.

Tasks: ``pi`` and ``cartpole`` of :mod:`mixtune.experiments.controllers`, ``mismatch-CASE`` for
the cases of :mod:`mixtune.experiments.mismatch` (policy (5.38), ``Theta = [0, 0.5]``). Every
strategy of a run meets the same plant noise (common random numbers); each has its own stream
for its own draws, derived from its name, so that adding a strategy changes no other result.

The regret is ``J(theta*) / J_opt - 1`` by the task's true cost; a query is over the limit when
its true cost is above the cost limit; the band is the recommendation's 95 % band, and its
coverage the share of runs whose true cost of ``theta*`` lies inside it.
"""

from __future__ import annotations

import functools
import json
import time
from dataclasses import dataclass, field, replace

import numpy as np

from .._files import claimed
from ..acquisition import Safety
from ..errors import MixtuneError
from ..policies import PI
from ..strategies import BOPlant, FixedSplit, RelayTuning, SafeOpt, SafeSequential, Simc
from ..study.study import simulate
from .sweep import run_sweep

__all__ = ["PEERS", "PeersConfig", "run_peers", "samples_to", "peer_task"]

#: Every strategy the experiment knows, in a fixed order (its index keys the strategy's stream).
PEERS = ("auto", "model-based", "model-free", "bo", "safeopt", "simc", "relay")
#: The regret the headline table counts plant samples to.
TARGET = 0.01


@dataclass(frozen=True)
class PeerTask:
    """What the experiment needs of a task: its problem at a budget, plant, true cost and limit."""

    name: str
    description: str
    base: object  # a controllers Task or a mismatch Case
    kind: str  # "controllers" or "mismatch"

    def problem(self, n_total: int, n_mc: int):
        p = self.base.problem(n_mc)
        return replace(p, n_total=int(n_total))

    def plant(self, random_state=None):
        return self.base.plant(random_state)

    @property
    def safe_theta(self) -> tuple:
        return tuple(self.base.safe_theta) if self.kind == "controllers" else (0.0,)

    def strategies(self) -> tuple:
        pi = isinstance(self.problem(200, 2).policy, PI) and self.problem(200, 2).simulator is None
        return tuple(s for s in PEERS if pi or s not in ("simc", "relay"))

    @property
    def noise_sd(self) -> float:
        """The output noise's standard deviation (the relay's hysteresis is twice it)."""
        from .controllers import NOISE

        return float(np.sqrt(NOISE))

    def truth(self, n_mc: int):
        """``(true_cost(theta), theta_opt, j_opt, limit)``."""
        if self.kind == "controllers":
            from .controllers import cost_limit, true_optimum

            theta_opt, j_opt = true_optimum(self.base)
            return self.base.true_cost, np.atleast_1d(theta_opt), float(j_opt), cost_limit(self.base)
        from .mismatch import TrueCost, cost_limit

        problem = self.base.problem(n_mc)
        tc = TrueCost(self.base, problem)
        theta_opt, j_opt = tc.optimum()
        return (lambda th: tc(np.asarray(th).reshape(-1))), np.array([theta_opt]), float(j_opt), \
            cost_limit(self.base, problem)


def peer_task(name: str) -> PeerTask:
    """``pi``, ``pid``, ``cartpole`` or ``mismatch-CASE``."""
    from .controllers import TASKS
    from .mismatch import CASES

    if name in TASKS:
        return PeerTask(name, TASKS[name].description, TASKS[name], "controllers")
    if name.startswith("mismatch-") and name[9:] in CASES:
        case = CASES[name[9:]]
        return PeerTask(name, case.description, case, "mismatch")
    known = list(TASKS) + [f"mismatch-{c}" for c in CASES]
    raise MixtuneError(f"unknown task {name!r}; choose from {', '.join(known)}")


@dataclass
class PeersConfig:
    task: str = "pi"
    runs: int = 50
    budgets: tuple = (100, 200, 400, 800, 1600)
    seed: int = 0
    #: sampled models per study (``None``: 1000, 200 for the cart-pole's simulator)
    n_mc: int | None = None
    strategies: tuple | None = None
    limit: float | None = field(default=None, repr=False)  # set by run_peers

    def check(self) -> "PeersConfig":
        task = peer_task(self.task)
        if self.runs < 1:
            raise MixtuneError(f"runs={self.runs} must be >= 1")
        if self.n_mc is None:
            self.n_mc = 200 if task.name == "cartpole" else 1000
        if self.n_mc < 2:
            raise MixtuneError(f"n_mc={self.n_mc} must be >= 2")
        L = task.problem(200, 2).spec.L
        bad = [b for b in self.budgets if not (int(b) == b and b >= L)]
        if not self.budgets or bad:
            raise MixtuneError(f"budgets {list(bad or self.budgets)}: each must be a whole number of samples >= one query "
                               f"(L = {L})")
        self.budgets = tuple(sorted({int(b) for b in self.budgets}))
        applicable = task.strategies()
        if self.strategies is None:
            self.strategies = applicable
        unknown = [s for s in self.strategies if s not in applicable]
        if unknown:
            raise MixtuneError(f"strategies {unknown} do not apply to task {self.task!r}; choose from "
                               f"{', '.join(applicable)}")
        return self


def _strategy(name: str, task: PeerTask, problem, limit: float, seed):
    safety = Safety(safe_theta=task.safe_theta, limit=limit)
    if name == "auto":
        return SafeSequential(problem, safety=safety, seed=seed)
    if name == "model-based":
        if task.kind == "mismatch":  # the 101-point grid, as in the mismatch tables
            problem = replace(problem, grid=np.linspace(*problem.bounds, 101))
        return FixedSplit(problem, 0, seed=seed)
    if name == "model-free":
        return FixedSplit(problem, problem.max_queries, 0, seed=seed)
    if name == "bo":
        return BOPlant(problem, seed=seed)
    if name == "safeopt":
        return SafeOpt(problem, safety=safety, seed=seed)
    if name == "relay":
        return RelayTuning(problem, seed=seed, hysteresis=2 * task.noise_sd)
    return Simc(problem, seed=seed)


def _one(item):
    """One study of one strategy at one budget; picklable for Dask."""
    config, name, n_tot, run = item
    task = peer_task(config.task)
    plant_ss = np.random.SeedSequence([config.seed, n_tot, run, 0])
    strat_ss = np.random.SeedSequence([config.seed, n_tot, run, 1 + PEERS.index(name)])
    problem = task.problem(n_tot, config.n_mc)
    rec, history = simulate(functools.partial(_strategy, name, task, problem, config.limit, strat_ss),
                            task.plant(np.random.default_rng(plant_ss)))
    queries = [np.asarray(r.theta, dtype=float).tolist() for r in history if r.kind == "query"]
    return {"strategy": name, "n_tot": int(n_tot), "seed": int(run), "theta_star": np.asarray(rec.theta_star).tolist(),
            "band": [float(rec.band[0]), float(rec.band[1])], "queries": queries}


def samples_to(budgets, medians, target: float = TARGET) -> dict:
    """Plant samples at which the median-regret curve first reaches ``target``, interpolated
    log-log between the budgets: ``{"samples": n, "bound": "="}``, ``"<="`` when it is there at
    the smallest budget already, ``">"`` (``samples`` the largest budget) when it never is."""
    b, m = np.asarray(budgets, dtype=float), np.maximum(np.asarray(medians, dtype=float), 1e-12)
    if m[0] <= target:
        return {"samples": float(b[0]), "bound": "<="}
    for i in range(1, b.size):
        if m[i] <= target:
            f = (np.log(target) - np.log(m[i - 1])) / (np.log(m[i]) - np.log(m[i - 1]))
            return {"samples": float(np.exp(np.log(b[i - 1]) + f * (np.log(b[i]) - np.log(b[i - 1])))), "bound": "="}
    return {"samples": float(b[-1]), "bound": ">"}


def sample_ratio(peer: dict, auto: dict) -> dict | None:
    """How many times the samples ``auto`` needs a peer needs (two :func:`samples_to` answers):
    ``{"ratio": r, "bound": "=" | ">=" | "<="}``, or ``None`` when the curves do not tell (both reach
    the target at the smallest budget, or neither at the largest)."""
    r = peer["samples"] / auto["samples"]
    pb, ab = peer["bound"], auto["bound"]
    if (pb, ab) in (("<=", "<="), (">", ">")):
        return None
    if ab == ">" or pb == "<=":
        return {"ratio": r, "bound": "<="}
    if ab == "<=" or pb == ">":
        return {"ratio": r, "bound": ">="}
    return {"ratio": r, "bound": "="}


def run_peers(config: PeersConfig, out_dir=None, *, workers: int = 1, scheduler: str | None = None) -> dict:
    """Every applicable strategy at every budget; write ``results.json`` and ``curves.png``."""
    config.check()
    task = peer_task(config.task)
    with claimed(out_dir, f"out/peers-{config.task}") as out:
        true_cost, theta_opt, j_opt, limit = task.truth(config.n_mc)
        config = replace(config, limit=limit)
        items = [(config, name, n, r) for n in config.budgets for r in range(config.runs) for name in config.strategies]
        t0 = time.perf_counter()
        runs = run_sweep(_one, items, workers=workers, scheduler=scheduler, description=f"peers {config.task}")
        wall = time.perf_counter() - t0
        for run in runs:
            run["true_cost"] = float(np.atleast_1d(true_cost(np.atleast_2d(run["theta_star"])))[0])
            run["regret"] = run["true_cost"] / j_opt - 1.0
            q = np.array(run["queries"], dtype=float)
            run["queries_over_limit"] = int(np.sum(np.atleast_1d(true_cost(q)) > limit)) if q.size else 0
            run["in_band"] = bool(run["band"][0] <= run["true_cost"] <= run["band"][1])
        results = {"experiment": "peers", "task": config.task, "description": task.description, "j_opt": j_opt,
                   "theta_opt": np.asarray(theta_opt, dtype=float).tolist(), "cost_limit": limit,
                   "settings": {"runs": config.runs, "budgets": list(config.budgets), "seed": config.seed,
                                "n_mc": config.n_mc, "L": task.problem(200, 2).spec.L, "workers": workers,
                                "wall_time_s": wall, "target_regret": TARGET},
                   "curves": curves(runs, config), "runs": runs}
        results["samples_to_target"] = {s: samples_to(config.budgets, [p["median"] for p in c])
                                        for s, c in results["curves"].items()}
        a = results["samples_to_target"].get("auto")
        results["auto_ratio"] = {s: sample_ratio(v, a) for s, v in results["samples_to_target"].items()
                                 if a is not None and s != "auto"}
        out.write("results.json", json.dumps(results, indent=1))
        curves_figure(results, out)
        return results | {"out_dir": str(out.path)}


def curves(runs: list[dict], config: PeersConfig) -> dict:
    """Per strategy and budget: median, quartiles and p90 of the regret, queries over the limit
    and the band's coverage."""
    out = {}
    for s in config.strategies:
        rows = []
        for n in config.budgets:
            rs = [r for r in runs if r["strategy"] == s and r["n_tot"] == n]
            reg = np.array([r["regret"] for r in rs])
            q1, med, q3, p90 = np.percentile(reg, [25, 50, 75, 90])
            rows.append({"n_tot": n, "median": float(med), "q25": float(q1), "q75": float(q3), "p90": float(p90),
                         "queries_over_limit": int(sum(r["queries_over_limit"] for r in rs)),
                         "band_coverage": float(np.mean([r["in_band"] for r in rs])), "n": len(rs)})
        out[s] = rows
    return out


def curves_figure(results: dict, out) -> None:
    """``curves.png``: median regret with the interquartile range against plant samples, log-log."""
    from .figures import pyplot

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.8))
    for k, (s, rows) in enumerate(results["curves"].items()):
        n = np.array([r["n_tot"] for r in rows])
        med, lo, hi = (np.maximum([r[key] for r in rows], 1e-6) for key in ("median", "q25", "q75"))
        ax.plot(n, med, "o-", color=f"C{k}", label=s, lw=2 if s == "auto" else 1.2)
        ax.fill_between(n, lo, hi, color=f"C{k}", alpha=0.12)
    ax.axhline(TARGET, color="k", ls=":", lw=1, label=f"regret {TARGET:.0%}")
    ax.set(xscale="log", yscale="log", xlabel="plant samples N_tot", ylabel="regret J(theta*)/J_opt - 1 (median, IQR)",
           title=f"{results['task']}: {results['settings']['runs']} runs per point")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8, ncol=2)
    fig.tight_layout()
    out.figure(fig, "curves.png", dpi=110)
    plt.close(fig)
