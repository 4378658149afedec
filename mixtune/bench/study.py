"""The study's answer time, on the prototype (``auto``, N_MC = 1000).

In process (:func:`run`): from ``tell`` to the next ``ask``. After the identification experiment the
tell refits the model, samples 1000 models, computes the cost curve and fits the surrogates; after a
query it refits them and the acquisition. The peer is the same work done directly by a fresh
strategy on the same history (no store; for a query, with the model already fitted), so the ratio
is the store's overhead.

Through the CLI (:func:`cli`), as the engineer drives it: every command a new process, on the
template's 1-D study and on a 2-D PI study; the peer of ``status`` and ``best`` is the same
command computing its answer again (the store's kept answers removed first). The processes run as
an installed Python runs them, with its bytecode cache (``PYTHONDONTWRITEBYTECODE`` unset): a
sandbox that sets it compiles mixtune's sources again in every command.
"""

from __future__ import annotations

import json
import os
import sqlite3
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from ..errors import BudgetExhaustedError
from ..plants import make_plant
from . import Figure

__all__ = ["run", "one_study", "cli", "cli_study"]


def one_study(path, seed):
    """Answer times of one default study on the prototype, and of the peer, per experiment kind."""
    from ..study import TEMPLATE, Study, parse_config
    from ..study.study import answer

    config = parse_config(tomllib.loads(TEMPLATE))
    plant = make_plant("prototype", random_state=seed)
    times, peer = {"identify": [], "query": []}, {"identify": [], "query": []}
    with Study.create(path, config, seed=seed) as study:
        while True:
            try:
                exp = study.ask()
            except BudgetExhaustedError:
                break
            u, y = answer(exp, plant, study.strategy.problem.policy)
            t0 = time.perf_counter()
            study.tell(exp.id, u, y)
            try:
                study.ask()
            except BudgetExhaustedError:
                pass
            times[exp.kind].append(time.perf_counter() - t0)
            history = study.history()
            fresh = config.strategy_object(seed)
            if exp.kind == "query":
                fresh.model_evidence(history)  # the model was fitted at an earlier tell, as in the study
            t0 = time.perf_counter()
            fresh.recommend(history)
            fresh.propose(history, len(history), 0)
            peer[exp.kind].append(time.perf_counter() - t0)
    return times, peer


def run(full: bool = False) -> list[Figure]:
    repeats = 3 if full else 1
    with tempfile.TemporaryDirectory() as tmp:
        one_study(Path(tmp) / "warm.db", 99)  # imports, first torch call
        acc = {"identify": ([], []), "query": ([], [])}
        with threadpool_limits(1):
            for r in range(repeats):
                t, pr = one_study(Path(tmp) / f"s{r}.db", r)
                for k in acc:
                    acc[k][0].extend(t[k])
                    acc[k][1].extend(pr[k])
    out = []
    for kind, target in (("identify", 5.0), ("query", 1.0)):
        t, pr = acc[kind]
        what = "an identification experiment" if kind == "identify" else "a query"
        out.append(Figure("answer-time", f"tell of {what} -> next ask (median of {len(t)})", float(np.median(t)), "s",
                          "the same fits without the store", float(np.median(pr)), float(np.median(pr) / np.median(t)),
                          target, notes={"max": float(np.max(t))}))
    return out


def _mt(*args) -> tuple[subprocess.CompletedProcess, float]:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "mixtune", *map(str, args)], capture_output=True, text=True, env=env)
    return r, time.perf_counter() - t0


def _config_text(d: int) -> str:
    from ..study import TEMPLATE

    if d == 1:
        return TEMPLATE
    return (TEMPLATE.replace('name = "thesis-integrator"', 'name = "pi"').replace("low = [0.0]", "low = [-0.2, 0.0]")
            .replace("high = [0.5]", "high = [0.2, 0.2]"))


def cli_study(folder: Path, d: int, seed: int = 0) -> dict:
    """Drive one default study through the CLI (``create``, then ``ask``/``tell`` until it is complete,
    then ``status`` and ``best``), every command a new process; wall times per command."""
    from ..policies import PI, ThesisIntegrator

    cfg, db = folder / f"study{d}.toml", folder / f"study{d}.db"
    cfg.write_text(_config_text(d))
    r, _ = _mt("study", "create", db, "--config", cfg, "--seed", seed)
    if r.returncode:
        raise RuntimeError(r.stderr)
    plant, policy = make_plant("prototype", random_state=seed), PI() if d == 2 else ThesisIntegrator()
    out = {"tell+ask identify": [], "tell+ask query": []}
    while True:
        r, t_ask = _mt("study", "ask", db)
        if r.returncode == 3:
            break
        exp = json.loads(r.stdout)
        if exp["kind"] == "identify":
            u = np.asarray(exp["u"])
            y = plant.identify(u)
        else:
            tr = plant.run(policy, np.asarray(exp["theta"]), exp["n_samples"], np.asarray(exp["reference"]))
            u, y = tr.u, tr.y
        data = folder / f"r{d}_{exp['id']}.csv"
        np.savetxt(data, np.column_stack([u, y]), delimiter=",", header="u,y", comments="", fmt="%.17g")
        r, t_tell = _mt("study", "tell", db, "--id", exp["id"], "--data", data)
        if r.returncode:
            raise RuntimeError(r.stderr)
        r, t_next = _mt("study", "ask", db)  # the next ask, as the engineer runs it after a tell
        out[f"tell+ask {exp['kind']}"].append(t_tell + t_next)
    for command in ("status", "best"):
        r, out[command] = _mt("study", command, db)
    cli_best = json.loads(r.stdout)["theta_star"]
    from ..study import Study, load_config

    with Study.create(folder / f"one{d}.db", load_config(cfg), seed=seed) as one:  # one process, same seeds
        out["same theta* in one process"] = one.optimize(make_plant("prototype", random_state=seed),
                                                          progress=False).theta_star.tolist() == cli_best
    for command in ("status", "best"):
        with sqlite3.connect(db) as conn:
            conn.execute("DELETE FROM answers")
        _, out[command + " (computed)"] = _mt("study", command, db)
    return out


def cli(full: bool = False) -> list[Figure]:
    figures = []
    with tempfile.TemporaryDirectory() as tmp:
        for d in (1, 2):
            t = cli_study(Path(tmp), d)
            for command in ("status", "best"):
                figures.append(Figure("answer-time-cli", f"CLI {command} on a finished {d}-D study", t[command], "s",
                                      f"the same {command} computing its answer", t[command + " (computed)"],
                                      t[command + " (computed)"] / t[command], 1.0,
                                      notes={"same theta* in one process": t["same theta* in one process"]}))
            for kind, target in (("query", 5.0), ("identify", 10.0)):
                what = "a query" if kind == "query" else "the identification"
                ts = t[f"tell+ask {kind}"]
                figures.append(Figure("answer-time-cli", f"CLI tell of {what} then ask, {d}-D (max of {len(ts)})",
                                      float(np.max(ts)), "s", target=target,
                                      notes={"each": [round(x, 3) for x in ts]}))
    return figures
