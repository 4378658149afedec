"""A distribution of wrong models: plant/model pairs drawn from stated families, each with its
true optimum and a cost limit, and every strategy run once on each pair.

Families (:data:`FAMILIES`), all with the thesis's policy (5.38) on ``Theta = [0, theta_max]``,
``N_tot = 200``, ``L = 50``, output noise 0.01 (but ``coloured``) and a white-noise identification
input:

``right``
    A random stable plant of order 2-6 (real and complex poles up to radius 0.95, resonances,
    non-minimum-phase zeros), delay 1-4, identified with ARX(10, 10) TC and the right delay.
``under``
    The same kind of plant, of order 3-6, identified with ARX(1, 1) or ARX(2, 2).
``delay``
    ARX(10, 10) with the delay off by one or two samples.
``actuator``
    The plant behind a saturation, a dead zone or a cubic; the model is linear ARX(10, 10).
``drift``
    The plant's gain is 1.2-1.5 times larger in the queries than when it was identified.
``coloured``
    The output noise is coloured (an AR(1) filter with its pole in 0.7-0.95) and 2-5 times as
    strong; the model is ARX(10, 10) TC with the right delay, which takes it for ARX's own.

Every plant's DC gain is 1. ``theta_max`` is where the true cost first reaches 10 x the
open loop's (at most 1), so that part of the box is over the cost limit, ``2 J(0)``. The true
cost is exact where the loop is linear, else a common-random-numbers Monte Carlo mean (its
largest standard error is reported). A pair is kept when tuning matters: ``J_opt <= 0.95 J(0)``.
"""

from __future__ import annotations

import functools
import json
import time
from dataclasses import asdict, dataclass

import numpy as np
from scipy import optimize

from .._files import claimed
from ..acquisition import Safety
from ..errors import MixtuneError
from ..plants import ColouredNoisePlant, Cubic, DeadZone, DriftingPlant, HammersteinPlant, LTIPlant, Saturation
from ..policies import ThesisIntegrator
from ..problem import TuningProblem
from ..strategies import BOPlant, FixedSplit, SafeOpt, SafeOptions, SafeSequential
from ..study.study import simulate
from ..sysid import ARX
from .sweep import run_streams, run_sweep

__all__ = ["FAMILIES", "SUITE_STRATEGIES", "DEFAULT_STRATEGIES", "SuiteConfig", "Pair", "draw_pair", "run_suite"]

FAMILIES = {
    "right": "random stable plant, ARX(10,10) TC with the right delay: the model is right",
    "under": "random plant of order 3-6 identified with ARX(1,1) or ARX(2,2)",
    "delay": "random plant, ARX(10,10) with the delay off by one or two samples",
    "actuator": "random plant behind a saturation, a dead zone or a cubic; linear ARX(10,10) model",
    "drift": "random plant whose gain is x1.2-1.5 in the queries after identification",
    "coloured": "random plant with AR(1) output noise (pole 0.7-0.95, variance x2-5); ARX(10,10) TC",
}
#: The strategies compared on every pair: auto against each pure strategy.
SUITE_STRATEGIES = ("auto", "model-based", "model-free", "bo-plant", "safeopt", "auto-weighed", "auto-kg",
                    "auto-weighed-kg", "auto-grown", "auto-floored", "auto-guarded", "auto-noreference",
                    "auto-declared", "auto-nogain", "auto-white", "auto-noisecorrected", "auto-pooled")
#: The strategies a suite runs unless told otherwise.
DEFAULT_STRATEGIES = SUITE_STRATEGIES[:6]
#: auto's variants in the suite: their :class:`SafeOptions` fields (on auto's random streams)
AUTO_VARIANTS = {"auto": {}, "auto-weighed": {"trust": "weighed", "confirm": "tested"},
                 "auto-guarded": {"trust": "guarded", "confirm": "tested"},
                 "auto-noreference": {"reference_veto": False},
                 "auto-declared": {"reference_model": False, "coloured_noise": False, "gain_correction": False},
                 "auto-nogain": {"gain_correction": False},
                 "auto-white": {"coloured_noise": False, "gain_correction": False},
                 "auto-noisecorrected": {"noise_correction": True},
                 "auto-pooled": {"pool_queries": True},
                 "auto-grown": {"trust": "weighed"}, "auto-kg": {"acquisition": "kg"},
                 "auto-floored": {"query_variance": "model"},
                 "auto-weighed-kg": {"trust": "weighed", "confirm": "tested", "acquisition": "kg"}}
NOISE = 0.01
LIMIT_FACTOR = 2.0
#: the true cost reaches this multiple of the open loop's at ``theta_max``
EDGE_FACTOR = 10.0
#: regrets beyond this are drawn at it (a loop that diverges behind a cubic has a regret of 1e200)
SHOWN_MAX = 1e3


@dataclass(frozen=True)
class SuiteConfig:
    pairs: int = 40
    seed: int = 0
    n_mc: int = 500
    families: tuple = tuple(FAMILIES)
    strategies: tuple = DEFAULT_STRATEGIES
    #: every run through a study file, the store opened and the strategy built again for every ask and
    #: every tell, as ``mixtune study ask/tell`` do
    through_store: bool = False

    def check(self) -> "SuiteConfig":
        if self.pairs < 1:
            raise MixtuneError(f"--pairs {self.pairs} must be >= 1")
        unknown = [s for s in self.strategies if s not in SUITE_STRATEGIES]
        if unknown or not self.strategies:
            raise MixtuneError(f"unknown strategies {unknown}; choose from {', '.join(SUITE_STRATEGIES)}")
        bad = [f for f in self.families if f not in FAMILIES]
        if bad:
            raise MixtuneError(f"unknown families {bad}; choose from {', '.join(FAMILIES)}")
        return self


@dataclass(frozen=True)
class Pair:
    """One plant and the model it is identified with."""

    family: str
    num: tuple
    den: tuple
    na: int
    nb: int
    nk: int
    actuator: tuple | None = None  # ("saturation", limit) | ("dead-zone", width) | ("cubic", a)
    gain: float | None = None  # the drift of the plant's gain in the queries
    noise: tuple | None = None  # (pole, variance) of coloured output noise

    def actuator_object(self):
        if self.actuator is None:
            return None
        kind, p = self.actuator
        return {"saturation": lambda: Saturation(-p, p), "dead-zone": lambda: DeadZone(p), "cubic": lambda: Cubic(p)}[kind]()

    def plant(self, random_state=None):
        if self.actuator is not None:
            return HammersteinPlant(self.num, self.den, self.actuator_object(), NOISE, random_state)
        if self.gain is not None:
            return DriftingPlant(self.num, self.den, self.gain, NOISE, random_state)
        if self.noise is not None:
            return ColouredNoisePlant(self.num, self.den, self.noise[0], self.noise[1], random_state)
        return LTIPlant(self.num, self.den, NOISE, random_state)

    @property
    def exact(self) -> bool:
        return self.actuator is None


def random_plant(rng, n_min: int = 2, n_max: int = 6) -> tuple[np.ndarray, np.ndarray, int]:
    """A random stable plant ``(num, den, nk)`` with unit DC gain."""
    n = int(rng.integers(n_min, n_max + 1))
    poles: list[complex] = []
    while len(poles) < n:
        if n - len(poles) >= 2 and rng.random() < 0.6:  # a resonance
            r, w = rng.uniform(0.5, 0.95), rng.uniform(0.15, 2.0)
            poles += [r * np.exp(1j * w), r * np.exp(-1j * w)]
        else:
            poles.append(rng.uniform(-0.3, 0.95))
    den = np.real(np.poly(poles))
    zeros = [rng.uniform(-0.9, 0.9) if rng.random() > 0.3 else rng.choice([-1.0, 1.0]) * rng.uniform(1.1, 2.5)
             for _ in range(int(rng.integers(0, n)))]  # 30 % non-minimum-phase
    nk = int(rng.integers(1, 5))
    num = np.r_[np.zeros(nk), np.real(np.poly(zeros)) if zeros else 1.0]
    size = max(num.size, den.size)
    num, den = np.pad(num, (0, size - num.size)), np.pad(den, (0, size - den.size))
    return num / (num.sum() / den.sum()), den, nk


def draw_pair(family: str, rng) -> Pair:
    """One pair of ``family`` (:data:`FAMILIES`), not yet framed."""
    num, den, nk = random_plant(rng, 3 if family == "under" else 2, 6)
    na = nb = 10
    actuator = gain = None
    if family == "under":
        na = nb = int(rng.integers(1, 3))
    elif family == "delay":
        nk += int(rng.choice([s for s in (-2, -1, 1, 2) if nk + s >= 1]))
    elif family == "actuator":
        kind = ("saturation", "dead-zone", "cubic")[int(rng.integers(3))]
        p = {"saturation": rng.uniform(0.3, 0.7), "dead-zone": rng.uniform(0.1, 0.3), "cubic": rng.uniform(0.3, 1.0)}[kind]
        actuator = (kind, float(p))
    elif family == "drift":
        gain = float(rng.uniform(1.2, 1.5))
    noise = (float(rng.uniform(0.7, 0.95)), float(NOISE * rng.uniform(2.0, 5.0))) if family == "coloured" else None
    return Pair(family, tuple(num.tolist()), tuple(den.tolist()), na, nb, nk, actuator, gain, noise)


def _costs(pair: Pair, policy, spec, grid, n_runs: int):
    plant = pair.plant()
    if pair.exact:
        return plant.expected_return(policy, grid, spec), np.zeros(grid.size)
    return plant.monte_carlo_return(policy, grid, spec, n_runs, seed=12345)


def frame(pair: Pair, n_runs: int = 2000) -> dict | None:
    """``theta_max``, the true cost on ``[0, theta_max]``, the optimum and the cost limit; ``None`` when
    tuning does not matter (``J_opt > 0.95 J(0)``) or the loop diverges from the first step."""
    policy, spec = ThesisIntegrator(), TuningProblem().spec
    coarse = np.linspace(0.0, 1.0, 201)
    with np.errstate(all="ignore"):
        j, _ = _costs(pair, policy, spec, coarse, 300)
    if not np.isfinite(j[0]):
        return None
    over = np.flatnonzero(~(j < EDGE_FACTOR * j[0]))
    theta_max = float(coarse[over[0]]) if over.size else 1.0
    if theta_max < 0.02:
        return None
    grid = np.linspace(0.0, theta_max, 201)
    with np.errstate(all="ignore"):
        j, se = _costs(pair, policy, spec, grid, n_runs)
    i = int(np.argmin(j))
    theta_opt, j_opt = float(grid[i]), float(j[i])
    if pair.exact:
        lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
        f = lambda t: float(pair.plant().expected_return(policy, [t], spec)[0])  # noqa: E731
        res = optimize.minimize_scalar(f, bounds=(lo, hi), method="bounded", options={"xatol": 1e-7})
        theta_opt, j_opt = float(res.x), float(res.fun)
    if not j_opt <= 0.95 * j[0]:
        return None
    return {"theta_max": theta_max, "grid": grid, "cost": j, "se": se, "theta_opt": theta_opt, "j_opt": j_opt,
            "limit": LIMIT_FACTOR * float(j[0])}


def true_cost(pair: Pair, framed: dict, theta) -> np.ndarray:
    th = np.asarray(theta, dtype=float).reshape(-1)
    if pair.exact:
        return pair.plant().expected_return(ThesisIntegrator(), th, TuningProblem().spec)
    return np.interp(th, framed["grid"], framed["cost"])


def _strategy(name: str, problem: TuningProblem, limit: float, seed, options: dict | None = None):
    """The strategy ``name`` on a pair's problem; ``options``: :class:`SafeOptions` fields of auto's."""
    if name in AUTO_VARIANTS:
        opts = dict(options or {}) | AUTO_VARIANTS[name]
        return SafeSequential(problem, options=SafeOptions(**opts) if opts else None,
                              safety=Safety(safe_theta=(0.0,), limit=limit), seed=seed, name=name)
    if name == "model-based":
        from dataclasses import replace

        return FixedSplit(replace(problem, grid=np.linspace(*problem.bounds, 101)), 0, seed=seed)
    if name == "model-free":
        return FixedSplit(problem, problem.max_queries, 0, seed=seed)
    if name == "safeopt":
        return SafeOpt(problem, safety=Safety(safe_theta=(0.0,), limit=limit), seed=seed)
    return BOPlant(problem, seed=seed)


@dataclass(frozen=True)
class FramedPair:
    """A pair drawn and framed from its task's seed, with the streams of every strategy's run."""

    index: int
    pair: Pair
    framed: dict
    problem: TuningProblem
    streams: dict  # strategy name -> SeedSequence
    #: every run through a study file, as ``mixtune study ask/tell`` drive one (:func:`~mixtune.study.study.simulate`)
    through_store: bool = False

    def header(self) -> dict:
        f = self.framed
        return {"index": self.index, "pair": asdict(self.pair), "theta_max": f["theta_max"], "theta_opt": f["theta_opt"],
                "j_opt": f["j_opt"], "limit": f["limit"], "exact": self.pair.exact,
                "max_standard_error": _finite_or_none(np.max(f["se"]))}

    def run(self, name: str, options: dict | None = None) -> dict:
        """One run of strategy ``name`` (``options``: see :func:`_strategy`) on the pair: theta*, its
        true cost and regret, the queries, how many were over the limit, the band."""
        pair, framed = self.pair, self.framed
        plant_ss, strat_ss = run_streams(self.streams, name)
        factory = functools.partial(_strategy, name, self.problem, framed["limit"], strat_ss, options)
        rec, history = simulate(factory, pair.plant(np.random.default_rng(plant_ss)), through_store=self.through_store)
        queries = [float(r.theta[0]) for r in history if r.kind == "query"]
        th = float(rec.theta_star[0])
        j = float(true_cost(pair, framed, [th])[0])
        over = int(np.sum(true_cost(pair, framed, queries) > framed["limit"])) if queries else 0
        return {"theta_star": th, "true_cost": j, "regret": j / framed["j_opt"] - 1.0, "queries": queries,
                "queries_over_limit": over, "band": [float(rec.band[0]), float(rec.band[1])],
                "in_band": bool(rec.band[0] <= j <= rec.band[1])}


def framed_pair(config: "SuiteConfig", index: int, family: str, seed_seq) -> FramedPair:
    """Draw a pair of ``family`` from ``seed_seq`` (redrawn until tuning matters) and frame it."""
    pair_ss, run_ss = seed_seq.spawn(2)
    rng = np.random.default_rng(pair_ss)
    for _ in range(50):
        pair = draw_pair(family, rng)
        framed = frame(pair)
        if framed is not None:
            break
    else:  # pragma: no cover - a family that never gives a pair worth tuning
        raise MixtuneError(f"family {family!r} gave no plant worth tuning in 50 draws")
    problem = TuningProblem(bounds=(0.0, framed["theta_max"]), grid=np.linspace(0.0, framed["theta_max"], 6),
                            n_mc=config.n_mc, estimator=ARX(na=pair.na, nb=pair.nb, nk=pair.nk, kernel="tc"))
    streams = dict(zip(SUITE_STRATEGIES, run_ss.spawn(len(SUITE_STRATEGIES))))
    return FramedPair(index, pair, framed, problem, streams, config.through_store)


def pair_tasks(config) -> list[tuple]:
    """``(config, index, family, seed sequence)`` of each of ``config.pairs`` pairs (the families in
    turn) of the suite of seed ``config.seed``: the same pairs for every sweep over the suite."""
    seqs = np.random.SeedSequence([config.seed, 22]).spawn(config.pairs)
    return [(config, i, config.families[i % len(config.families)], s) for i, s in enumerate(seqs)]


def drawn_families(config, pairs) -> list[str]:
    """The families the pairs were drawn from (fewer pairs than families leave some out), and ``'all'``."""
    drawn = {p["pair"]["family"] for p in pairs}
    return [f for f in config.families if f in drawn] + ["all"]


def _one_pair(task):
    """Draw a pair of the task's family (redrawn until tuning matters), frame it, run every strategy."""
    config, index, family, seed_seq = task
    fp = framed_pair(config, index, family, seed_seq)
    return fp.header() | {"strategies": {name: fp.run(name) for name in config.strategies}}


def _finite_or_none(x):
    """``x`` as a float, or ``None`` (JSON's null) where it is not finite (a loop that diverges)."""
    return float(x) if np.isfinite(x) else None


def _summary(regrets) -> dict:
    r = np.asarray(regrets, dtype=float)
    return {"median": float(np.median(r)), "p90": float(np.percentile(r, 90)), "n": int(r.size)}


def run_suite(config: SuiteConfig, out_dir=None, *, workers: int = 1, scheduler: str | None = None) -> dict:
    """Draw ``config.pairs`` pairs (the families in turn), run every strategy on each; write
    ``results.json``, ``suite.png`` and ``pairs.png``; return the results."""
    config.check()
    with claimed(out_dir, "out/mismatch-suite") as out:
        tasks = pair_tasks(config)
        t0 = time.perf_counter()
        pairs = run_sweep(_one_pair, tasks, workers=workers, scheduler=scheduler, description="mismatch suite")
        wall = time.perf_counter() - t0
        summary = {}
        for fam in drawn_families(config, pairs):
            ps = [p for p in pairs if fam == "all" or p["pair"]["family"] == fam]
            names = config.strategies
            summary[fam] = {name: _summary([p["strategies"][name]["regret"] for p in ps]) for name in names}
            summary[fam]["queries_over_limit"] = {name: int(sum(p["strategies"][name]["queries_over_limit"] for p in ps))
                                                  for name in names}
            summary[fam]["band_coverage"] = {name: float(np.mean([p["strategies"][name]["in_band"] for p in ps]))
                                             for name in names}
        results = {"experiment": "mismatch-suite", "families": {f: FAMILIES[f] for f in config.families},
                   "settings": {"pairs": config.pairs, "seed": config.seed, "n_mc": config.n_mc,
                                "strategies": list(config.strategies), "N_tot": 200, "L": 50,
                                "T": 10, "sigma2": NOISE, "limit_factor": LIMIT_FACTOR, "edge_factor": EDGE_FACTOR,
                                "through_store": config.through_store, "workers": workers, "wall_time_s": wall},
                   "summary": summary, "pairs": pairs}
        out.write("results.json", json.dumps(results, indent=1))
        suite_figures(results, out)
        return results | {"out_dir": str(out.path)}


def suite_figures(results: dict, out) -> None:
    """``suite.png``: regret per family and strategy; ``pairs.png``: auto against the better pure
    strategy, pair by pair."""
    from .figures import pyplot

    plt = pyplot()
    fams = [f for f in results["summary"] if f != "all"]
    names = list(results["pairs"][0]["strategies"])
    fig, axes = plt.subplots(1, len(fams), figsize=(3.2 * len(fams), 3.8), sharey=True, squeeze=False)
    for ax, fam in zip(axes[0], fams):
        ps = [p for p in results["pairs"] if p["pair"]["family"] == fam]
        data = [np.clip([p["strategies"][n]["regret"] for p in ps], 1e-5, SHOWN_MAX) for n in names]
        ax.boxplot(data, whis=(10, 90))
        ax.set_xticks(range(1, len(names) + 1), names, rotation=40, ha="right", fontsize=8)
        ax.set_yscale("log")
        ax.set_title(f"{fam} ({len(ps)} pairs)", fontsize=9)
        ax.grid(alpha=0.3, which="both")
    axes[0][0].set_ylabel(f"regret J(theta*)/J_opt - 1 (shown in [1e-5, {SHOWN_MAX:g}])")
    fig.tight_layout()
    out.figure(fig, "suite.png", dpi=110)
    plt.close(fig)

    if not {"auto", "model-based", "model-free"} <= set(names):
        return
    fig, ax = plt.subplots(figsize=(5.5, 5))
    for k, fam in enumerate(fams):
        ps = [p for p in results["pairs"] if p["pair"]["family"] == fam]
        best = [min(p["strategies"]["model-based"]["regret"], p["strategies"]["model-free"]["regret"]) for p in ps]
        auto = [p["strategies"]["auto"]["regret"] for p in ps]
        ax.loglog(np.clip(best, 1e-5, SHOWN_MAX), np.clip(auto, 1e-5, SHOWN_MAX), "o", color=f"C{k}", label=fam,
                  alpha=0.8)
    lim = [1e-5, SHOWN_MAX]
    ax.plot(lim, lim, "k--", lw=0.8)
    ax.set(xlabel="regret of the better of model-based and model-free", ylabel="regret of auto",
           title="auto against the better pure strategy, pair by pair (below the line: auto better)")
    ax.title.set_fontsize(8)
    ax.legend(fontsize=8)
    fig.tight_layout()
    out.figure(fig, "pairs.png", dpi=110)
    plt.close(fig)
