"""The study's answer time: from ``tell`` to the next ``ask``, on the prototype (``auto``, N_MC = 1000).

After the identification experiment the tell refits the model, samples 1000 models, computes the
cost curve and fits the surrogates; after a query it refits them and the acquisition. The peer is
the same work done directly by a fresh strategy on the same history (no store; for a query, with
the model already fitted, as the study has it from the earlier tell), so the ratio is the store's
overhead.
"""

from __future__ import annotations

import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from ..errors import BudgetExhaustedError
from ..plants import make_plant
from . import Figure

__all__ = ["run", "one_study"]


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
