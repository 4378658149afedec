import csv
import json
from dataclasses import replace

import numpy as np
import pytest

from mixtune.errors import BudgetExceededError, MixtuneError
from mixtune.experiments.prototype import PrototypeConfig, _one_run
from mixtune.plants import make_plant
from mixtune.study import Study, parse_config
from mixtune.study.study import answer

from .conftest import MIXED2, config_dict


def _answer(study, exp, plant):
    return answer(exp, plant, study.strategy.problem.policy)


def test_a_file_study_gives_the_theta_star_of_the_matching_reproduce_run(tmp_path):
    """The strategy logic exists once: a study on disk == the run of `reproduce prototype` with the same seeds."""
    pc = PrototypeConfig(runs=1, seed=3, n_mc=40, designs={"log": PrototypeConfig().designs["log"]})
    ref = _one_run((pc, 0, np.random.SeedSequence(3).spawn(1)[0], False))
    config = parse_config(config_dict({("model", "n_mc"): 40, **MIXED2}))
    children = np.random.SeedSequence(3).spawn(1)[0].spawn(5)  # model-based, mixed-1, mixed-2, ...
    plant_ss, strat_ss = children[2].spawn(2)
    plant = make_plant("prototype", random_state=np.random.default_rng(plant_ss))
    with Study.create(tmp_path / "s.db", config, seed=strat_ss) as study:
        while True:
            try:
                exp = study.ask()
            except BudgetExceededError:
                break
            best = study.tell(exp.id, *_answer(study, exp, plant))
    assert best.theta_star[0] == ref["theta_star"]["log"]["mixed-2"]


def test_stopping_and_resuming_changes_nothing(tmp_path, small_config):
    """Close the store after every ask and every tell: the same experiments and theta* as in one go."""
    plant_a, plant_b = (make_plant("prototype", random_state=5) for _ in range(2))
    with Study.create(tmp_path / "a.db", small_config, seed=9) as a:
        best_a = a.optimize(plant_a, progress=False)
    Study.create(tmp_path / "b.db", small_config, seed=9).close()
    while True:
        with Study.open(tmp_path / "b.db") as b:
            try:
                exp = b.ask()
            except BudgetExceededError:
                break
        with Study.open(tmp_path / "b.db") as b:
            b.tell(exp.id, *_answer(b, exp, plant_b), recommend=False)
    with Study.open(tmp_path / "a.db") as a, Study.open(tmp_path / "b.db") as b:
        ha, hb = a.history(), b.history()
        # auto: identify, a safe query, then the rest identified (the model confirmed) or queried
        assert [r.kind for r in ha] == [r.kind for r in hb] and len(ha) >= 3 and ha[1].kind == "query"
        for ra, rb in zip(ha, hb):
            np.testing.assert_array_equal(ra.u, rb.u)
            np.testing.assert_array_equal(ra.y, rb.y)
        assert b.best().theta_star == best_a.theta_star


def test_a_new_process_takes_the_kept_curves_and_fits_instead_of_computing_them(tmp_path, small_config, monkeypatch):
    """What one tell derived (the sampled models' curves, the GP fits, the checks of earlier histories)
    is kept in the store: recomputing theta* in a new process simulates no sampled model on the
    model-based grid and fits no GP, and gives the same theta* to the last digit."""
    import mixtune.estimate
    import mixtune.evidence
    from mixtune import optim

    plant = make_plant("prototype", random_state=5)
    with Study.create(tmp_path / "s.db", small_config, seed=9) as study:
        best = study.optimize(plant, progress=False)
        grid = study.strategy.mb_grid.shape[0]
        assert len(study.history()) >= 3
    blob = [k for k in Study.open(tmp_path / "s.db").store.blob_keys("memo:")]
    assert len(blob) >= 1 and ":curves:" in blob[0]
    sims, fits = [], []
    real_cost, real_fit = mixtune.estimate.model_based_cost, optim._fit
    monkeypatch.setattr(mixtune.evidence, "model_based_cost",
                        lambda samples, policy, theta, *a, **k: sims.append(len(theta)) or real_cost(samples, policy, theta, *a, **k))
    monkeypatch.setattr(optim, "_fit", lambda m: fits.append(1) or real_fit(m))
    with Study.open(tmp_path / "s.db") as again:
        rec = again.best()
    assert np.array_equal(rec.theta_star, best.theta_star) and rec.band == best.band
    assert grid not in sims and fits == []
    # a damaged blob and no memo: the same answer computed from scratch
    import sqlite3

    with sqlite3.connect(tmp_path / "s.db") as conn:
        conn.execute("UPDATE answers SET value = ? WHERE key = ?", (sqlite3.Binary(b"not an npz"), blob[0]))
        conn.execute("DELETE FROM answers WHERE typeof(value) = 'text'")
    with Study.open(tmp_path / "s.db") as fresh:
        assert np.array_equal(fresh.best().theta_star, best.theta_star)
    assert grid in sims and fits


def test_stale_pending_experiments_are_listed(tmp_path, small_config):
    with Study.create(tmp_path / "s.db", small_config, seed=0) as study:
        e = study.ask()
        assert study.status(with_best=False, now=e_time(study) + 3600)["stale"] == []
        assert study.status(with_best=False, now=e_time(study) + 25 * 3600)["stale"] == [e.id]


def e_time(study):
    return study.store.experiments("pending")[0].asked_at


def test_export_holds_every_sample(tmp_path, small_config):
    with Study.create(tmp_path / "s.db", small_config, seed=1) as study:
        study.optimize(make_plant("prototype", random_state=2), progress=False)
        paths = study.export(tmp_path / "ex")
        hist = study.history()
        with pytest.raises(MixtuneError, match="already exists"):
            study.export(tmp_path / "ex")
    rows = list(csv.DictReader(open(paths[1])))
    assert len(rows) == 200
    for rec in hist:
        mine = [r for r in rows if int(r["id"]) == rec.id]
        np.testing.assert_array_equal([float(r["y"]) for r in mine], rec.y)
        np.testing.assert_array_equal([float(r["u"]) for r in mine], rec.u)
    doc = json.loads(paths[2].read_text())
    assert doc["budget"]["used"] == 200 and len(doc["experiments"]) == len(hist) >= 3
    exps = list(csv.DictReader(open(paths[0])))
    q = [e for e in exps if e["kind"] == "query"]
    assert all(float(e["J_mf"]) > 0 for e in q)


def test_the_model_check_line_says_whether_the_queries_contradict_the_model():
    from mixtune.checks import ModelChecks

    ok = ModelChecks(misfit=0.07, cost_p=0.4, simulation_p=0.3, gain=-0.04, gain_p=0.6, p=0.35)
    assert ok.line() == "the queries agree with the model (p = 0.35: costs 0.4, outputs 0.3, gain -4% at 0.6; misfit 0.07)"
    assert "contradict" in replace(ok, simulation_p=1e-5, p=3e-4).line()
    assert "contradict" in replace(ok, misfit=0.6).line()  # the model misses its own data
    # the level is the strategy's: p = 0.03 rejects at 5 % and not at 1 %
    assert replace(ok, p=0.03).rejected and not replace(ok, p=0.03, level=0.01).rejected
    assert ModelChecks.from_dict(ok.to_dict()) == ok
    from mixtune.study.report import limits_line

    assert limits_line([-0.31234, None]) == "actuator limits found: [-0.312, open]"
