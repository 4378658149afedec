"""The study's answer time: from `tell` to the next `ask`, on the prototype (mixed-2, N_MC = 1000).

After the identification experiment the tell refits the model, samples 1000 models, computes the
cost curve and fits the fusion GP; after a query it refits the GP. The peer is the same work done
directly by a fresh strategy on the same history (no store; for a query, with the model already
fitted, as the study has it from the earlier tell), so the ratio is the store's overhead.

    python benchmarks/study_answer_time.py [--repeats 3]
"""

from __future__ import annotations

import argparse
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from mixtune.plants import make_plant
from mixtune.study import TEMPLATE, Study, parse_config
from mixtune.study.study import answer


def one_study(path, seed):
    config = parse_config(tomllib.loads(TEMPLATE))
    plant = make_plant("prototype", random_state=seed)
    times, peer = {"identify": [], "query": []}, {"identify": [], "query": []}
    with Study.create(path, config, seed=seed) as study:
        while True:
            try:
                exp = study.ask()
            except ValueError:
                break
            u, y = answer(exp, plant, study.strategy.setting.policy)
            t0 = time.perf_counter()
            study.tell(exp.id, u, y)
            try:
                study.ask()
            except ValueError:
                pass
            times[exp.kind].append(time.perf_counter() - t0)
            # peer: the same fits from the same history, without the store, on a fresh strategy
            history = study.history()
            fresh = config.strategy_object(seed)
            if exp.kind == "query":
                fresh.model_based(history)  # the model was fitted at an earlier tell, as in the study
            t0 = time.perf_counter()
            fresh.recommend(history)
            fresh.propose(history, len(history), 0)
            peer[exp.kind].append(time.perf_counter() - t0)
    return times, peer


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args()
    one_study(Path(tempfile.mkdtemp()) / "warm.db", 99)  # imports, first torch call
    acc = {"identify": ([], []), "query": ([], [])}
    with threadpool_limits(1):
        for r in range(args.repeats):
            t, pr = one_study(Path(tempfile.mkdtemp()) / "s.db", r)
            for k in acc:
                acc[k][0].extend(t[k])
                acc[k][1].extend(pr[k])
    for kind, (t, pr) in acc.items():
        print(f"tell({kind}) -> next ask: median {np.median(t):.3f} s over {len(t)} (target: "
              f"{'5' if kind == 'identify' else '1'} s); the same fits without the store {np.median(pr):.3f} s; "
              f"ratio {np.median(t) / np.median(pr):.2f}x")


if __name__ == "__main__":
    main()
