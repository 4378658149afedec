"""The study page (``mixtune study dashboard``) on a store of 1,000 told experiments.

The page's first load fits the study's surrogate once; a refresh after another process commits a
change (what the page does after a ``tell``) reads the store again and reuses the fits of the same
records. Figures: the page itself, one refresh after a change (every JSON route the page reads),
the first load, and the growth of the server's Python memory over an hour of the page's polling
(3,600 version polls, the store changed once a minute). The peer of a refresh is
``mixtune study status`` of the same store, a new process that computes ``theta*`` (the records
were told without a recommendation, so the store keeps none).
"""

from __future__ import annotations

import gc
import subprocess
import sys
import tempfile
import time
import tomllib
import tracemalloc
from pathlib import Path

import numpy as np

from . import Figure

__all__ = ["run", "thousand_experiments"]

REFRESH = ("/api/status", "/api/best", "/api/surface", "/api/records", "/api/next")


def thousand_experiments(path, n: int = 1000):
    """A model-free study of ``n`` told queries of 5 samples on the prototype (told without
    recommending, so that building it takes seconds, not a fit per record)."""
    from ..plants import make_plant
    from ..study import TEMPLATE, Study, parse_config
    from ..study.study import answer

    doc = tomllib.loads(TEMPLATE)
    doc["task"].update(T=5, L=5)
    doc["budget"]["n_tot"] = 5 * n
    doc["strategy"] = {"name": "model-free"}
    doc["model"]["n_mc"] = 50
    plant = make_plant("prototype", random_state=0)
    with Study.create(path, parse_config(doc), seed=0) as study:
        for _ in range(n):
            exp = study.ask()
            study.tell(exp.id, *answer(exp, plant, study.strategy.problem.policy), recommend=False)


def run(full: bool = False) -> list[Figure]:
    from starlette.testclient import TestClient

    from ..study import Store
    from ..study.dashboard import create_app

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "big.db"
        thousand_experiments(path)
        with TestClient(create_app(path)) as client:
            t0 = time.perf_counter()
            for route in ("/api/version",) + REFRESH:
                assert client.get(route).status_code == 200
            first = time.perf_counter() - t0
            page = min(_timed(lambda: client.get("/")) for _ in range(5))
            with Store(path) as writer:  # another process's commit: the page's answers are stale
                def changed(i):
                    writer.keep_answer("0" * 64 + f":bench{i}", i)

                refreshes = []
                for i in range(5):
                    changed(i)
                    refreshes.append(_timed(lambda: [client.get(r) for r in ("/api/version",) + REFRESH]))
                refresh = float(np.median(refreshes))
                tracemalloc.start()  # it counts what is allocated from here on: warm the kept answers first
                for i in range(2):
                    changed(50 + i)
                    for r in ("/api/version",) + REFRESH:
                        client.get(r)
                gc.collect()
                before = tracemalloc.get_traced_memory()[0]
                polls = 3600
                for i in range(polls):
                    if i % 60 == 0:
                        changed(100 + i)
                    if client.get("/api/version").status_code == 200 and i % 60 == 0:
                        for r in REFRESH:
                            client.get(r)
                gc.collect()
                growth = (tracemalloc.get_traced_memory()[0] - before) / 2**20
                tracemalloc.stop()
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "mixtune", "study", "status", str(path)], capture_output=True, check=True)
        cli = time.perf_counter() - t0
    return [
        Figure("dashboard", "page of a 1,000-experiment study", page, "s", target=0.5),
        Figure("dashboard", "one refresh of a 1,000-experiment study after a change (every JSON route, median of 5)",
               refresh, "s", "mixtune study status of the same store", cli, cli / refresh, 0.5,
               notes={"first load s": first, "each": [round(x, 3) for x in refreshes]}),
        Figure("dashboard", f"Python memory growth over {polls} polls and {polls // 60} refreshes", growth, "MiB",
               target=1.0),
    ]


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0
