"""No told record and no config makes a study unusable: impossible records and configs that
cannot run are refused before anything is stored; a record the strategy cannot use is kept,
rejected with the reason, charged, exported, and left out of the fit."""

import csv
import json
import sqlite3
import subprocess
import sys

import numpy as np
import pytest

from mixtune.errors import MixtuneError, StoreError
from mixtune.plants import make_plant
from mixtune.strategies import FixedSplit
from mixtune.study import Store, Study, parse_config



def mt(*args):
    return subprocess.run([sys.executable, "-m", "mixtune", *map(str, args)], capture_output=True, text=True)


def _still_works(study):
    st = study.status()
    exp = study.ask()
    return st, exp, study.best()


def _identified(path, config):
    """A study whose identification is told, its first query pending."""
    study = Study.create(path, config, seed=0)
    e = study.ask()
    study.tell(e.id, e.u, make_plant("prototype", random_state=0).identify(e.u), recommend=False)
    return study


@pytest.mark.parametrize("bad, message", [
    (lambda n: np.r_[np.zeros(n - 1), 1e308], "whose squares overflow"),
    (lambda n: np.r_[np.linspace(0, 1, n - 1), 1e200], "whose squares overflow"),
    (lambda n: np.zeros(n), "is constant"),
])
def test_an_impossible_identification_record_is_refused_and_the_study_goes_on(tmp_path, small_config, bad, message):
    with Study.create(tmp_path / "s.db", small_config, seed=0) as study:
        e = study.ask()
        with pytest.raises(MixtuneError, match=message):
            study.tell(e.id, e.u, bad(e.n_samples))
        st, again, best = _still_works(study)
        assert st["experiments"][0]["state"] == "pending" and again.id == e.id and best is None


@pytest.mark.parametrize("y, message", [
    (np.r_[np.ones(49), 1e200], "whose squares overflow"),
    (np.ones((50, 2)), "2 columns"),  # a 2-D y told to a scalar query
])
def test_an_impossible_query_record_is_refused_and_the_study_goes_on(tmp_path, small_config, y, message):
    with _identified(tmp_path / "s.db", small_config) as study:
        q = study.ask()
        assert q.kind == "query"
        with pytest.raises(MixtuneError, match=message):
            study.tell(q.id, np.zeros(50), y)
        st, again, best = _still_works(study)
        assert [e["state"] for e in st["experiments"]] == ["told", "pending"] and again.id == q.id
        assert best is not None and np.isfinite(best.predicted_cost)


@pytest.mark.parametrize("line, value, message", [
    ("reference = 1.0", "nan", r"\[task\] reference: Input should be a finite number"),
    ("reference = 1.0", "1e308", r"\[task\] reference: must lie within \+-1e\+150"),
    ("amplitude = 1.0", "inf", r"\[identification\] amplitude: Input should be a finite number"),
    ("n_mc = 1000", "100000000000", r"\[model\] n_mc: Input should be less than or equal to 100000"),
    ("n_tot = 200", "1000000000000", r"\[budget\] n_tot: Input should be less than or equal to 10000000"),
    ("n_tot = 200", "true", r"\[budget\] n_tot: Input should be a valid integer"),
    ("n_mc = 1000", '"50"', r"\[model\] n_mc: Input should be a valid integer"),
])
def test_a_config_that_cannot_run_is_refused_at_create(tmp_path, line, value, message):
    import tomllib

    from mixtune.study.config import TEMPLATE

    import re

    pattern = re.compile("^" + re.escape(line), re.MULTILINE)  # the key's own line, not a comment naming it
    assert pattern.search(TEMPLATE)
    doc = pattern.sub(line.split("=")[0] + "= " + value, TEMPLATE, count=1)
    with pytest.raises(MixtuneError, match=message):
        parse_config(tomllib.loads(doc))
    cfg = tmp_path / "study.toml"
    cfg.write_text(doc)
    r = mt("study", "create", tmp_path / "s.db", "--config", cfg)
    assert r.returncode == 2 and "Traceback" not in r.stderr and not (tmp_path / "s.db").exists(), r.stderr
    assert ("Input should be" in r.stderr) or ("must lie within" in r.stderr)


class _Picky(FixedSplit):
    """The mixed-2 split, whose fit cannot use a query whose first output is exactly 42."""

    def recommend(self, history, design=None):
        if any(r.kind == "query" and r.y[0] == 42.0 for r in history):
            raise MixtuneError("the fit cannot use this record")
        return super().recommend(history, design)


def test_a_record_the_strategy_cannot_use_is_kept_rejected_and_left_out(tmp_path, mixed2_config):
    path = tmp_path / "s.db"
    store = Study.create(path, mixed2_config, seed=0).store
    study = Study(store, _Picky(mixed2_config.problem(), 2, seed=0), mixed2_config)
    plant = make_plant("prototype", random_state=0)
    e = study.ask()
    study.tell(e.id, e.u, plant.identify(e.u))
    q = study.ask()
    y = plant.run(study.strategy.problem.policy, q.theta, 50, q.reference).y
    rec = study.tell(q.id, np.zeros(50), np.r_[42.0, y[1:]])  # passes every check, then the fit fails
    assert rec is not None and len(rec.evidence.mf) == 0  # theta* without it
    st = study.status()
    assert [(x["state"], x.get("reason", "")[:40]) for x in st["experiments"]] == \
        [("told", ""), ("rejected", "the strategy cannot use this record: the")]
    assert st["budget"]["used"] == 150  # a plant ran to produce it: it is charged
    assert [r.id for r in study.history()] == [e.id]
    again = study.ask()  # the strategy plans without it: its second query is asked again
    assert again.kind == "query" and again.id == q.id + 1
    paths = study.export(tmp_path / "out")
    rows = list(csv.DictReader(open(paths[0])))
    assert rows[1]["state"] == "told" and rows[1]["rejected"].startswith("the strategy cannot use")
    assert json.loads(paths[2].read_text())["experiments"][1]["rejected"].startswith("the strategy")
    study.close()
    with Store(path) as s:  # kept in the file, across processes
        assert s.rejections() == {q.id: st["experiments"][1]["reason"]}


def test_a_failure_that_is_not_the_record_s_doing_rejects_nothing(tmp_path, mixed2_config):
    class Broken(FixedSplit):
        def recommend(self, history, design=None):
            raise MixtuneError("broken whatever the data")

    store = Study.create(tmp_path / "s.db", mixed2_config, seed=0).store
    study = Study(store, Broken(mixed2_config.problem(), 2, seed=0), mixed2_config)
    e = study.ask()
    with pytest.raises(MixtuneError, match="broken"):
        study.tell(e.id, e.u, make_plant("prototype", random_state=0).identify(e.u))
    assert store.rejections() == {} and study.history()[0].id == e.id


def test_a_hand_edited_store_or_an_id_beyond_sqlite_is_one_line(tmp_path, small_config):
    path = tmp_path / "s.db"
    with _identified(path, small_config):
        pass
    r = mt("study", "tell", path, "--id", 2**70, "--data", tmp_path / "none.csv")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    conn = sqlite3.connect(path)
    conn.execute("UPDATE experiments SET y = '[1, 2, oops' WHERE id = 1")
    conn.commit()
    r = mt("study", "status", path)
    assert r.returncode == 2 and "Traceback" not in r.stderr and "edited by hand" in r.stderr
    conn.execute("UPDATE experiments SET y = '[1.0]' WHERE id = 1")
    conn.execute("UPDATE meta SET value = '{oops' WHERE key = 'n_tot'")
    conn.commit()
    conn.close()
    with pytest.raises(StoreError, match="edited by hand"):
        Store(path).meta()
    r = mt("study", "status", path)
    assert r.returncode == 2 and "Traceback" not in r.stderr and "edited by hand" in r.stderr


def test_a_simulated_study_fails_on_a_record_its_strategy_cannot_use(tmp_path, mixed2_config):
    """A lab's study keeps such a record as rejected and goes on; a sweep's simulated plant that
    produces one shows a bug, and is not quietly measured without it."""
    from mixtune.study.study import simulate

    plant = make_plant("prototype", random_state=0)

    class FortyTwo:  # the prototype, whose queries all start at 42
        def identify(self, u):
            return plant.identify(u)

        def run(self, policy, theta, L, reference=1.0):
            tr = plant.run(policy, theta, L, reference)
            tr.y[0] = 42.0
            return tr

    problem = mixed2_config.problem()
    # in memory the tells do not recommend: the last best() meets both records, and fails
    with pytest.raises((RuntimeError, MixtuneError), match="cannot use this record"):
        simulate(lambda: _Picky(problem, 2, seed=0), FortyTwo())
    # through a study file each tell recommends, rejects its record and goes on, as a lab's study does
    with pytest.raises(RuntimeError, match="rejected simulated record 2 \\(2 in all\\): the strategy cannot use"):
        simulate(lambda: _Picky(problem, 2, seed=0), FortyTwo(), through_store=True, folder=tmp_path)
    rec, history = simulate(lambda: _Picky(problem, 2, seed=0), plant)  # nothing to reject: as before
    assert rec is not None and [r.kind for r in history] == ["identify", "query", "query"]
