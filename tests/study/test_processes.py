"""Real processes: a study killed at random moments of its tells, and two processes telling at once."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np

from mixtune.study import Store, Study, parse_config

from .conftest import config_dict

# ask -> tell forever; the told data are a known function of the id, so a torn write would show
CHILD = r"""
import json, sys
import numpy as np
from mixtune.errors import StoreError
from mixtune.study import Study
path, tag, n = sys.argv[1], float(sys.argv[2]), int(sys.argv[3])
study = Study.open(path, timeout=60)
study.strategy  # built on first use: build it before the kills start
print("ready", flush=True)
told = []
for _ in range(n):
    e = study.ask()
    t = np.arange(e.n_samples)
    try:
        study.tell(e.id, np.cos(t + e.id), tag + np.sin(t + e.id), recommend=False)
        told.append(e.id)
    except StoreError as exc:
        assert "already told" in str(exc), exc
print(json.dumps(told), flush=True)
"""


def _store(path):
    cfg = parse_config(config_dict({("strategy", "name"): "model-free", ("strategy", "acquisition"): None,
                                    ("budget", "n_tot"): 50 * 100_000}))
    Study.create(path, cfg, seed=0).close()


def _check(path, tags=(0.0,)):
    """Every told row holds exactly the data one process sent; the ledger adds up."""
    with Store(path) as s:  # opening runs SQLite's quick_check
        rows = s.experiments()
        budget = s.budget()
    told = [r for r in rows if r.state == "told"]
    assert sum(r.state == "pending" for r in rows) <= 1
    assert [r.step for r in rows] == list(range(len(rows)))
    owner = {}
    for r in told:
        t = np.arange(r.n_samples)
        np.testing.assert_array_equal(r.u, np.cos(t + r.id))
        tag = [g for g in tags if np.array_equal(r.y, g + np.sin(t + r.id))]
        assert len(tag) == 1, f"experiment {r.id} holds data no process sent"
        owner[r.id] = tag[0]
    assert budget["used"] == 50 * len(told) and budget["reserved"] == 50 * (len(rows) - len(told)
                                                                            - sum(r.state == "cancelled" for r in rows))
    return owner


def _spawn(path, tag=0.0, n=10**6):
    return subprocess.Popen([sys.executable, "-c", CHILD, str(path), str(tag), str(n)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def test_kill_9_at_random_moments_leaves_a_consistent_store(tmp_path):
    rng = np.random.default_rng(0)
    kills, batch = 30, 6
    told_total = 0
    for b in range(kills // batch):
        paths = [tmp_path / f"k{b}_{i}.db" for i in range(batch)]
        for p in paths:
            _store(p)
        procs = [_spawn(p) for p in paths]
        for p in procs:
            assert p.stdout.readline().strip() == "ready", p.stderr.read()
        for p in procs:
            time.sleep(rng.uniform(0.0, 0.08))
            os.kill(p.pid, signal.SIGKILL)
        for p, path in zip(procs, paths):
            p.wait()
            assert p.returncode == -signal.SIGKILL
            told_total += len(_check(path))
            # and the study goes on from the store
            with Study.open(path) as study:
                e = study.ask()
                study.tell(e.id, np.cos(np.arange(50) + e.id), np.sin(np.arange(50) + e.id), recommend=False)
            _check(path)
    assert told_total > kills  # the kills landed while experiments were being told


def test_two_processes_telling_at_once_lose_nothing(tmp_path):
    path = tmp_path / "two.db"
    _store(path)
    procs = [_spawn(path, tag, 40) for tag in (0.0, 1000.0)]
    outs = [p.communicate(timeout=300) for p in procs]
    for p, (out, err) in zip(procs, outs):
        assert p.returncode == 0, err
    claimed = [json.loads(out.strip().splitlines()[-1]) for out, _ in outs]
    owner = _check(path, tags=(0.0, 1000.0))
    assert sorted(claimed[0] + claimed[1]) == sorted(owner)  # every successful tell is stored, nothing else
    assert all(owner[i] == 0.0 for i in claimed[0]) and all(owner[i] == 1000.0 for i in claimed[1])
    assert len(owner) >= 40
