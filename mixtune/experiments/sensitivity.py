"""How far ``auto``'s result moves when each of its remaining constants is halved or doubled.

Each constant of :data:`CONSTANTS` is set to ``factor x`` its value for one run of ``auto`` on
every pair of the suite (:mod:`mixtune.experiments.suite`); the pairs, the plant's noise and the
strategy's seed are those of the unperturbed run (common random numbers), so that a change of a
median is the constant's doing. A family's median regret *moves* when it changes by more than
its bootstrap standard error (over the pairs of the unperturbed run).
"""

from __future__ import annotations

import importlib
import json
import time
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from .._files import claimed
from ..errors import MixtuneError
from .suite import FAMILIES, SuiteConfig, drawn_families, framed_pair, pair_tasks
from .sweep import run_sweep

__all__ = ["CONSTANTS", "SensitivityConfig", "overridden", "run_sensitivity", "median_standard_error", "variant_label"]


@dataclass(frozen=True)
class Constant:
    """A constant of ``auto``'s decisions: the modules that hold it (``None``: a field of
    :class:`~mixtune.strategies.SafeOptions`) and what it is."""

    modules: tuple | None
    what: str


#: auto's decision constants that no data sets; their values are read where they are defined
CONSTANTS = {
    "AUTO_SPLIT": Constant(("mixtune.strategies.safe",), "share of N_tot identified before the first query"),
    "SUGGESTIVE_EVIDENCE": Constant(("mixtune.strategies.safe",), "nats gained by an input nonlinearity on the first "
                                    "record above which a second record is identified first"),
    "MAX_MISFIT": Constant(("mixtune.checks", "mixtune.evidence", "mixtune.strategies.safe"),
                           "simulation misfit (sd ratio) beyond which the model misses its own data"),
    "check_level": Constant(None, "level at which the queries reject the model"),
    "DISCREPANCY_SD": Constant(("mixtune.surrogates",), "prior sd of log J_plant - log J_model"),
    "MISFIT_GAIN": Constant(("mixtune.surrogates",), "widening of that prior sd per unit of misfit"),
    "GUARD_LENGTHSCALE": Constant(("mixtune.surrogates",), "largest length-scale of the shape guard's "
                                  "discrepancy (unit box)"),
    "INDEPENDENCE_LEVEL": Constant(("mixtune.evidence",), "level of the whiteness and input-independence tests "
                                   "that tell coloured noise from model error"),
    "CROSS_CORRELATION_LAGS": Constant(("mixtune.evidence",), "lags of the residual's cross-correlation with the "
                                       "input in that test"),
    "SEARCH_LEVEL": Constant(("mixtune.evidence",), "level of the test of the linear model's residual on past inputs' "
                             "squares and cubes below which an input nonlinearity is searched for"),
}


def default_value(name: str) -> float:
    """The value ``name`` has when nothing overrides it."""
    c = CONSTANTS[name]
    if c.modules is None:
        from ..strategies import SafeOptions

        return float(getattr(SafeOptions(), name))
    return float(getattr(importlib.import_module(c.modules[0]), name))


@contextmanager
def overridden(values: dict):
    """Set module constants of :data:`CONSTANTS` to ``values`` (a name -> value mapping) for the
    duration; option constants are left to the caller (:func:`option_values`). Restores on exit."""
    saved = []
    try:
        for name, value in values.items():
            mods = CONSTANTS[name].modules
            for mod in mods or ():
                m = importlib.import_module(mod)
                saved.append((m, name, getattr(m, name)))
                setattr(m, name, type(getattr(m, name))(value))
        yield
    finally:
        for m, name, old in reversed(saved):
            setattr(m, name, old)


def option_values(values: dict) -> dict:
    """The :class:`~mixtune.strategies.SafeOptions` fields among ``values``."""
    return {k: v for k, v in values.items() if CONSTANTS[k].modules is None}


#: the constants whose changed value must stay in a range: (test, what a value outside it is)
_RANGES = {
    "check_level": (lambda v: 0 < v < 1, "is not a level in (0, 1)"),
    "INDEPENDENCE_LEVEL": (lambda v: 0 < v < 1, "is not a level in (0, 1)"),
    "AUTO_SPLIT": (lambda v: 0 < v < 1, "is not a share in (0, 1)"),
    "CROSS_CORRELATION_LAGS": (lambda v: int(v) >= 1, "leaves no lag to test"),
}


@dataclass(frozen=True)
class SensitivityConfig:
    pairs: int = 200
    seed: int = 0
    n_mc: int = 500
    factors: tuple = (0.5, 2.0)
    constants: tuple = tuple(CONSTANTS)
    families: tuple = tuple(FAMILIES)

    def check(self) -> "SensitivityConfig":
        SuiteConfig(pairs=self.pairs, seed=self.seed, n_mc=self.n_mc, families=self.families).check()
        unknown = [c for c in self.constants if c not in CONSTANTS]
        if unknown or not self.constants:
            raise MixtuneError(f"unknown constants {unknown}; choose from {', '.join(CONSTANTS)}")
        if not self.factors or not all(np.isfinite(f) and f > 0 for f in self.factors):
            raise MixtuneError(f"factors {list(self.factors)} must be positive numbers")
        for name in self.constants:
            ok, what = _RANGES.get(name, (None, None))
            for f in self.factors:
                v = f * default_value(name)
                if ok is not None and not ok(v):
                    raise MixtuneError(f"{name} x {f:g} = {v:g} {what}")
        return self

    def variants(self) -> list[tuple[str, float | None]]:
        """``(constant, factor)`` of every run; ``(None, None)`` first: the unperturbed one."""
        return [(None, None)] + [(c, f) for c in self.constants for f in self.factors]


def _one_pair(task):
    """Every variant of auto on one pair of the suite."""
    config, index, family, seed_seq = task
    fp = framed_pair(SuiteConfig(n_mc=config.n_mc), index, family, seed_seq)
    runs = []
    for name, factor in config.variants():
        values = {} if name is None else {name: factor * default_value(name)}
        with overridden(values):
            r = fp.run("auto", option_values(values))
        runs.append({"constant": name, "factor": factor, "regret": r["regret"],
                     "queries_over_limit": r["queries_over_limit"], "in_band": r["in_band"]})
    return fp.header() | {"runs": runs}


def median_standard_error(x, n_boot: int = 2000, seed: int = 0) -> float:
    """Bootstrap standard error of the median of ``x``."""
    x = np.asarray(x, dtype=float)
    idx = np.random.default_rng(seed).integers(0, x.size, size=(n_boot, x.size))
    return float(np.std(np.median(x[idx], axis=1), ddof=1))


def variant_label(name, factor) -> str:
    """How a variant is named in tables and figures: ``"as is"`` or ``"NAME x FACTOR"``."""
    return "as is" if name is None else f"{name} x {factor:g}"


def run_sensitivity(config: SensitivityConfig, out_dir=None, *, workers: int = 1, scheduler: str | None = None) -> dict:
    """Run every variant on ``config.pairs`` pairs of the suite (the suite's seeds: the unperturbed
    variant is the suite's ``auto``); write ``results.json`` and ``sensitivity.png``."""
    config.check()
    with claimed(out_dir, "out/sensitivity") as out:
        tasks = pair_tasks(config)
        t0 = time.perf_counter()
        pairs = run_sweep(_one_pair, tasks, workers=workers, scheduler=scheduler, description="sensitivity")
        wall = time.perf_counter() - t0
        variants = config.variants()
        summary = {}
        for fam in drawn_families(config, pairs):
            ps = [p for p in pairs if fam == "all" or p["pair"]["family"] == fam]
            base = [p["runs"][0]["regret"] for p in ps]
            se = median_standard_error(base)
            rows = []
            for k, (name, factor) in enumerate(variants):
                r = np.array([p["runs"][k]["regret"] for p in ps])
                med = float(np.median(r))
                rows.append({"constant": name, "factor": factor, "median": med, "p90": float(np.percentile(r, 90)),
                             "change": med - float(np.median(base)),
                             "queries_over_limit": int(sum(p["runs"][k]["queries_over_limit"] for p in ps)),
                             "band_coverage": float(np.mean([p["runs"][k]["in_band"] for p in ps]))})
            summary[fam] = {"n": len(ps), "median_standard_error": se, "variants": rows,
                            "moved": [variant_label(r["constant"], r["factor"]) for r in rows[1:] if abs(r["change"]) > se]}
        results = {"experiment": "sensitivity",
                   "constants": {c: {"value": default_value(c), "what": CONSTANTS[c].what} for c in config.constants},
                   "settings": {"pairs": config.pairs, "seed": config.seed, "n_mc": config.n_mc,
                                "factors": list(config.factors), "families": list(config.families),
                                "workers": workers, "wall_time_s": wall},
                   "summary": summary, "pairs": pairs}
        out.write("results.json", json.dumps(results, indent=1))
        sensitivity_figure(results, out)
        return results | {"out_dir": str(out.path)}


def sensitivity_figure(results: dict, out) -> None:
    """``sensitivity.png``: each variant's change of the median regret per family, against the
    unperturbed median's standard error (the grey band)."""
    from .figures import pyplot

    plt = pyplot()
    fams = list(results["summary"])
    rows = results["summary"][fams[0]]["variants"][1:]
    labels = [variant_label(r["constant"], r["factor"]) for r in rows]
    fig, axes = plt.subplots(1, len(fams), figsize=(2.4 * len(fams) + 1.5, 0.3 * len(rows) + 1.6), sharey=True,
                             squeeze=False)
    y = np.arange(len(rows))
    for ax, fam in zip(axes[0], fams):
        s = results["summary"][fam]
        se = 100 * s["median_standard_error"]
        ch = np.array([100 * r["change"] for r in s["variants"][1:]])
        ax.axvspan(-se, se, color="0.85")
        ax.axvline(0, color="k", lw=0.6)
        ax.plot(ch, y, "o", color="C0")
        moved = np.abs(ch) > se
        ax.plot(ch[moved], y[moved], "o", color="C3")
        base = 100 * s["variants"][0]["median"]
        ax.set_title(f"{fam} ({s['n']}): median {base:.3g} %", fontsize=8)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=7)
        ax.ticklabel_format(axis="x", useOffset=False, style="plain")
        ax.set_xlabel("change of median regret (points of %)", fontsize=7)
    axes[0][0].set_yticks(y, labels)
    axes[0][0].invert_yaxis()
    fig.suptitle("auto with one constant halved or doubled (red: moved by more than the median's standard error)",
                 fontsize=9)
    fig.tight_layout()
    out.figure(fig, "sensitivity.png", dpi=110)
    plt.close(fig)
