"""The study through the CLI alone, as a lab user would drive it."""

import json
import subprocess
import sys

import numpy as np

from mixtune.plants import make_plant
from mixtune.policies import ThesisIntegrator
from mixtune.costs import ReturnSpec
from mixtune.study import Store


def mt(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "mixtune", *map(str, args)], capture_output=True, text=True, cwd=cwd)


def _rows(db):
    with Store(db) as s:
        return [(r.id, r.state, r.asked_at, None if r.y is None else r.y.tolist()) for r in s.experiments()]


def _user_error(r, *fragments, code=2):
    assert r.returncode == code, (r.stdout, r.stderr)
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) <= 2
    for f in fragments:
        assert f in r.stderr.replace("\n", " "), r.stderr


def test_a_whole_study_through_the_cli(tmp_path):
    cfg = tmp_path / "study.toml"
    r = mt("study", "template")
    assert r.returncode == 0
    cfg.write_text(r.stdout.replace("n_mc = 1000", "n_mc = 200"))
    db = tmp_path / "study.db"
    assert mt("study", "create", db, "--config", cfg, "--seed", "4").returncode == 0
    lab = make_plant("prototype", random_state=123)  # the "real" plant the operator runs
    n_exp = 0
    while True:
        r = mt("study", "ask", db)
        if r.returncode == 3:
            assert "complete" in r.stderr
            break
        assert r.returncode == 0, r.stderr
        exp = json.loads(r.stdout)
        if exp["kind"] == "identify":
            u = np.array(exp["u"])
            y = lab.identify(u)
        else:
            traj = lab.run(ThesisIntegrator(), exp["theta"], exp["n_samples"], np.array(exp["reference"]))
            u, y = traj.u, traj.y
        data = tmp_path / f"run{exp['id']}.csv"
        np.savetxt(data, np.column_stack([u, y]), delimiter=",", header="u,y", comments="", fmt="%.17g")
        r = mt("study", "tell", db, "--id", exp["id"], "--data", data)
        assert r.returncode == 0, r.stderr
        told = json.loads(r.stdout)
        assert {"theta_star", "predicted_cost", "band", "surrogate", "cost_limit", "safe_interval"} <= set(told)
        lo, hi = told["safe_interval"]
        if exp["kind"] == "query":  # every query the study asked lay in the safe set it had then
            assert safe[0] - 1e-12 <= exp["theta"][0] <= safe[1] + 1e-12
        safe = (lo, hi)
        n_exp += 1
    # auto: identify 50, query where the model puts the optimum; the query confirms the model,
    # so the other 100 samples identify it further
    assert n_exp == 3
    status = json.loads(mt("study", "status", db).stdout)
    assert status["budget"] == {"n_tot": 200, "used": 200, "reserved": 0, "left": 0}
    assert [e["state"] for e in status["experiments"]] == ["told"] * 3 and status["stale"] == []
    best = json.loads(mt("study", "best", db).stdout)
    assert best["band"][0] <= best["predicted_cost"] <= best["band"][1]
    true_cost = make_plant("prototype").expected_return(ThesisIntegrator(), best["theta_star"], ReturnSpec())[0]
    assert true_cost < 8.10  # J_opt = 8.014: within 1 % of the best controller
    # a process per command, answers kept in the store, gives what one process gives, to the last digit
    from mixtune.study import Study, load_config

    with Study.create(tmp_path / "one.db", load_config(cfg), seed=4) as one:
        same = one.optimize(make_plant("prototype", random_state=123), progress=False)
    assert best["theta_star"] == same.theta_star.tolist() and best["predicted_cost"] == same.predicted_cost
    # the operator's data leave the store whole
    assert mt("study", "export", db, "--out", tmp_path / "ex").returncode == 0
    samples = np.genfromtxt(tmp_path / "ex" / "samples.csv", delimiter=",", names=True)
    assert samples.size == 200
    np.testing.assert_array_equal(samples["u"][samples["id"] == 1], np.array(json.loads(
        (tmp_path / "ex" / "study.json").read_text())["experiments"][0]["u"]))


def test_simulate_report_and_run(tmp_path):
    cfg = tmp_path / "study.toml"
    cfg.write_text(mt("study", "template").stdout.replace("n_mc = 1000", "n_mc = 100"))
    db = tmp_path / "s.db"
    assert mt("study", "create", db, "--config", cfg, "--seed", "1").returncode == 0
    r = mt("study", "simulate", db, "--seed", "2")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["true_cost"] >= 8.0139 and 0 <= out["theta_star"][0] <= 0.5
    # what the plant's queries said of the model comes with the recommendation
    assert set(out["model_checks"]) == {"misfit", "cost_p", "simulation_p", "gain", "gain_p", "p", "level", "by",
                                        "rejected"}
    assert all(0 <= out["model_checks"][k] <= 1 for k in ("cost_p", "simulation_p", "gain_p", "p"))
    assert mt("study", "report", db, "--out", tmp_path / "rep").returncode == 0
    assert (tmp_path / "rep" / "study.png").stat().st_size > 10_000
    limited = cfg.read_text().replace("# output_low = -1.0 ", "output_low = -1.0 ").replace(
        "# output_high = 2.0 ", "output_high = 0.5 ")
    assert "\noutput_high = 0.5" in limited
    cfg.write_text(limited)
    r = mt("run", cfg, "--runs", "2", "--out", tmp_path / "run")
    assert r.returncode == 0, r.stderr
    res = json.loads((tmp_path / "run" / "results.json").read_text())
    assert len(res["studies"]) == 2 and all(s["true_cost"] >= 8.0139 for s in res["studies"])
    assert (tmp_path / "run" / "fig_run.png").exists()
    # the sweep counts the queries over the cost limit and the output samples outside the limits
    assert res["queries_over_limit"] == 0 and res["samples_outside"] == sum(s["samples_outside"] for s in res["studies"])
    assert all(len(s["queries"]) >= 1 for s in res["studies"])
    assert "0 queries over the cost limit" in r.stdout and "output samples outside" in r.stdout


def test_bad_input_at_the_cli_is_one_line_and_leaves_the_store_unchanged(tmp_path):
    cfg = tmp_path / "study.toml"
    text = mt("study", "template").stdout
    cfg.write_text(text.replace("n_tot = 200", "n_tot = 200\nfoo = 1"))
    _user_error(mt("study", "create", tmp_path / "x.db", "--config", cfg), "[budget] foo is not a known key")
    assert not (tmp_path / "x.db").exists()
    cfg.write_text(text.replace("n_mc = 1000", "n_mc = 20"))
    db = tmp_path / "s.db"
    assert mt("study", "create", db, "--config", cfg).returncode == 0
    _user_error(mt("study", "create", db, "--config", cfg), "already exists")
    exp = json.loads(mt("study", "ask", db).stdout)
    before = _rows(db)
    nan = tmp_path / "nan.csv"
    nan.write_text("u,y\n" + "\n".join(f"{u!r},{'nan' if i == 5 else 0.0}" for i, u in enumerate(exp["u"])))
    _user_error(mt("study", "tell", db, "--id", exp["id"], "--data", nan), "NaN/inf", "row 6")
    short = tmp_path / "short.csv"
    short.write_text("u,y\n" + "\n".join(f"{u!r},0" for u in exp["u"][:-1]))
    _user_error(mt("study", "tell", db, "--id", exp["id"], "--data", short), "asked for 50 samples")
    other = tmp_path / "other.csv"
    other.write_text("u,y\n" + "\n".join(f"{u!r},{i}" for i, u in enumerate(exp["u"][::-1])))
    _user_error(mt("study", "tell", db, "--id", exp["id"], "--data", other), "is not the one asked")
    _user_error(mt("study", "tell", db, "--id", 7, "--data", short), "no experiment 7")
    assert json.loads(mt("study", "status", db).stdout)["budget"]["reserved"] == 50
    notes = tmp_path / "notes.db"
    notes.write_text("not a store")
    _user_error(mt("study", "status", notes), "not a mixtune study store")
    _user_error(mt("study", "ask", tmp_path / "none.db"), "there is no study store")
    assert _rows(db) == before


def test_create_under_a_file_size_limit_and_report_of_no_store_are_one_line_and_leave_nothing(tmp_path):
    import resource

    cfg = tmp_path / "study.toml"
    cfg.write_text(mt("study", "template").stdout)

    def small_files():  # the store's first pages do not fit in 1 KiB
        resource.setrlimit(resource.RLIMIT_FSIZE, (1024, 1024))

    r = subprocess.run([sys.executable, "-m", "mixtune", "study", "create", str(tmp_path / "s.db"), "--config",
                        str(cfg)], capture_output=True, text=True, preexec_fn=small_files)
    _user_error(r, "cannot write the new store", "file-size limit")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["study.toml"]  # no store, no temporary file
    _user_error(mt("study", "report", tmp_path / "none.db", "--out", tmp_path / "rep" / "x"), "no study store")
    assert not (tmp_path / "rep").exists()


def test_best_says_when_the_flexible_reference_replaced_a_misfitting_model(tmp_path):
    """An engineer declares ARX(2,2) for the prototype, every command a new process: ARX(2,2)
    misses its identification data, ARX(10,10) TC with delay 1 reproduces them and takes its place,
    and `best` says so with the declared model's misfit; `reference_model = false` keeps ARX(2,2)."""
    template = mt("study", "template").stdout.replace("n_mc = 1000", "n_mc = 200")
    template = template.replace("na = 10\nnb = 10\n", "na = 2\nnb = 2\n", 1)
    assert "na = 2\nnb = 2\n" in template
    got = {}
    for keep in (False, True):
        cfg = tmp_path / f"study-{keep}.toml"
        cfg.write_text(template.replace('name = "auto"', 'name = "auto"\nreference_model = false', 1) if keep
                       else template)
        db = tmp_path / f"study-{keep}.db"
        assert mt("study", "create", db, "--config", cfg, "--seed", "3").returncode == 0
        r = mt("study", "simulate", db, "--seed", "1")
        assert r.returncode == 0, r.stderr
        r = mt("study", "best", db)
        assert r.returncode == 0, r.stderr
        got[keep] = json.loads(r.stdout)
    replaced = got[False]["model_replaced"]
    assert replaced["model"] == "ARX(10,10) TC, delay 1" and replaced["declared_misfit"] > 0.5
    assert got[False]["model_checks"]["misfit"] < 0.2
    assert "model_replaced" not in got[True] and got[True]["model_checks"]["misfit"] > 0.5
