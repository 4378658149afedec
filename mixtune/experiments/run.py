"""``mixtune run CONFIG.toml``: independent simulated studies of one config, locally or on Dask."""

from __future__ import annotations

import json
import time

import numpy as np

from ..plants import LTIPlant
from ..study import Study, StudyConfig
from .._files import claimed
from .figures import pyplot
from .sweep import run_sweep
from ..errors import MixtuneError

__all__ = ["run_config"]


def _one_study(task):
    """One simulated study; picklable for Dask."""
    config_json, seed_seq = task
    config = StudyConfig.model_validate_json(config_json)
    strat_ss, plant_ss = seed_seq.spawn(2)
    strategy = config.strategy_object(strat_ss)
    plant = config.make_plant(np.random.default_rng(plant_ss))
    p = strategy.problem
    with Study.simulated(strategy) as study:
        rec = study.optimize(plant, progress=False)
        history = study.history()
        outside = [study.output_outside(r.id) for r in history] if p.output_limits is not None else None
    queries = np.array([r.theta for r in history if r.kind == "query"]).reshape(-1, p.dim)
    out = {"theta_star": rec.theta_star.tolist(), "predicted_cost": rec.predicted_cost, "band": list(rec.band),
           "queries": queries.tolist()}
    if outside is not None:  # every sample of the plant's output outside [safety] output_low/high
        out["samples_outside"] = int(sum(outside))
    if isinstance(plant, LTIPlant):
        out["true_cost"] = float(plant.expected_return(p.policy, rec.theta_star[None, :], p.spec, p.reference)[0])
        if rec.cost_limit is not None and queries.size:
            j = plant.expected_return(p.policy, queries, p.spec, p.reference)
            out["queries_over_limit"] = int(np.sum(j > rec.cost_limit))
    return out


def run_config(config: StudyConfig, out_dir=None, *, runs: int = 20, seed: int = 0, workers: int = 1,
               scheduler: str | None = None) -> dict:
    """Run ``runs`` simulated studies; write ``results.json`` and ``fig_run.png`` to ``out_dir``."""
    if runs < 1:
        raise MixtuneError(f"--runs {runs} must be >= 1")
    if config.plant is None:
        raise MixtuneError("the config has no [plant] section; `mixtune run` simulates the plant, so add one")
    config.problem()._check()  # fail on a bad config before any work
    with claimed(out_dir, "out/run") as out:
        return _run_config(config, out, runs, seed, workers, scheduler)


def _run_config(config, out, runs, seed, workers, scheduler):
    t0 = time.perf_counter()
    tasks = [(config.model_dump_json(), s) for s in np.random.SeedSequence(seed).spawn(runs)]
    res = run_sweep(_one_study, tasks, workers=workers, scheduler=scheduler, description="simulated studies")
    results = {"experiment": "run", "config": config.model_dump(mode="json"), "runs": runs, "seed": seed,
               "workers": workers, "wall_time_s": time.perf_counter() - t0, "studies": res}
    if all("true_cost" in r for r in res):
        tc = np.array([r["true_cost"] for r in res])
        q25, q50, q75, q90 = np.percentile(tc, [25, 50, 75, 90])
        results["true_cost_summary"] = {"median": q50, "iqr": q75 - q25, "p90": q90, "max": float(tc.max())}
    for key in ("queries_over_limit", "samples_outside"):
        if any(key in r for r in res):
            results[key] = int(sum(r.get(key, 0) for r in res))
    out.write("results.json", json.dumps(results, indent=1))
    _figure(results, out)
    return results | {"out_dir": str(out.path)}


def _figure(results, out):
    plt = pyplot()
    studies = results["studies"]
    th = np.array([s["theta_star"] for s in studies])
    has_true = "true_cost_summary" in results
    fig, axes = plt.subplots(1, 2 if has_true else 1, figsize=(11 if has_true else 6, 4), squeeze=False)
    ax = axes[0, 0]
    for k in range(th.shape[1]):
        ax.hist(th[:, k], bins=30, alpha=0.6, label=f"theta[{k}]")
    ax.set(xlabel="theta*", ylabel="studies", title=f"theta* of {len(studies)} simulated studies")
    ax.legend()
    if has_true:
        ax = axes[0, 1]
        tc = [s["true_cost"] for s in studies]
        ax.boxplot([tc], tick_labels=[results["config"]["strategy"]["name"]])
        ax.set(yscale="log", ylabel="true expected cost of theta*",
               title=f"median {results['true_cost_summary']['median']:.4g}, p90 {results['true_cost_summary']['p90']:.4g}")
        ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    out.figure(fig, "fig_run.png", dpi=110)
    plt.close(fig)
