"""The study's page: every route in every state of a study, read-only, escaped; and a real browser."""

import hashlib
import json
import shutil
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from mixtune.errors import BudgetExhaustedError
from mixtune.plants import make_plant
from mixtune.study import Study, parse_config
from mixtune.study.study import answer

from .conftest import config_dict

pytest.importorskip("starlette")
pytest.importorskip("httpx2")

PI = {("policy", "name"): "pi", ("theta", "low"): [-0.2, 0.0], ("theta", "high"): [0.2, 0.2]}
ROUTES = ("/", "/static/plotly.min.js", "/api/version", "/api/status", "/api/best", "/api/surface", "/api/records",
          "/api/next")


def _config(d, extra=None):
    changes = {("model", "n_mc"): 50, ("signals", "y_unit"): "m", ("signals", "u_unit"): "V", **(extra or {})}
    return parse_config(config_dict({**changes, **(PI if d == 2 else {})}))


def _answer(study, exp, seed=0):
    return answer(exp, make_plant("prototype", random_state=seed), study.strategy.problem.policy)


def make_study(path, state, d=1, config=None):
    """A study in ``state``: new, pending (identification asked), queried (identification and a query
    told), spent (the budget used up), rejected (a told query kept but rejected)."""
    study = Study.create(path, config or _config(d), seed=0)
    if state == "new":
        return study
    e = study.ask()
    if state == "pending":
        return study
    study.tell(e.id, *_answer(study, e))
    if state == "spent":
        while True:
            try:
                exp = study.ask()
            except BudgetExhaustedError:
                return study
            study.tell(exp.id, *_answer(study, exp))
    q = study.ask()
    study.tell(q.id, *_answer(study, q))
    if state == "rejected":
        study.store.reject(q.id, "the strategy cannot use this record: <b>a test</b>")
    return study


def _digest(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


@pytest.fixture
def client_of():
    from starlette.testclient import TestClient

    from mixtune.study.dashboard import create_app

    made = []

    def make(path):
        c = TestClient(create_app(path))
        c.__enter__()
        made.append(c)
        return c
    yield make
    for c in made:
        c.__exit__(None, None, None)


@pytest.mark.parametrize("state, d", [("new", 1), ("pending", 1), ("queried", 1), ("spent", 1), ("rejected", 1),
                                      ("queried", 2), ("pending", 2)])
def test_every_route_in_every_state_agrees_with_the_cli_and_never_writes(tmp_path, client_of, state, d):
    path = tmp_path / "s.db"
    study = make_study(path, state, d)
    status, best = study.status(), study.best_dict()
    study.close()
    before = _digest(path)
    c = client_of(path)
    for route in ROUTES:
        r = c.get(route)
        assert r.status_code == 200, (route, r.text[:200])
    assert c.get("/api/status").json() == json.loads(json.dumps(status))
    assert c.get("/api/best").json() == json.loads(json.dumps(best))
    surface = c.get("/api/surface").json()
    if state in ("new", "pending"):
        assert surface["empty"] is True
    else:
        assert surface["theta_star"] == best["theta_star"] and surface["d"] == d
        n = c.get("/api/status").json()
        told = [e for e in n["experiments"] if e["state"] in ("told",) and e["kind"] == "query"]
        assert len(surface["queries"]) == len(told)  # a rejected query is left out, as in the fit
        if d == 1:
            curve = surface["curve"]
            assert all(lo <= m <= hi for lo, m, hi in zip(curve["low"], curve["mean"], curve["high"]))
        else:
            assert len(surface["contour"]["z"]) == len(surface["contour"]["y"])
    records = c.get("/api/records").json()
    assert [r["id"] for r in records["records"]] == [e["id"] for e in status["experiments"]
                                                      if e["state"] in ("told", "rejected")]
    assert records["u_unit"] == "V" and records["y_unit"] == "m"
    nxt = c.get("/api/next").json()
    if state == "pending":
        assert nxt["pending"] and nxt["experiment"]["id"] == status["experiments"][-1]["id"]
    elif state == "spent":
        assert nxt["done"]
    else:
        assert nxt["pending"] is False and nxt["experiment"]["kind"] in ("identify", "query")
    if state == "rejected":
        assert c.get("/api/status").json()["experiments"][-1]["reason"].endswith("<b>a test</b>")  # JSON, not HTML
    assert _digest(path) == before  # the page never writes the store: not even a kept answer
    with Study.open(path) as again:  # and asking there reserved nothing
        assert again.status()["budget"] == status["budget"]


def test_paths_outside_the_routes_and_html_in_the_config_fail_safely(tmp_path, client_of):
    name = "a<script>alert(1).db"
    path = tmp_path / name
    make_study(path, "queried", config=_config(1, {("signals", "y_unit"): "<script>x</script>"})).close()
    c = client_of(path)
    page = c.get("/").text
    assert "<script>x</script>" not in page and "<script>alert" not in page
    assert "a&lt;script&gt;alert(1).db" in page
    for bad in ("/static/../s.db", "/static/..%2f..%2fetc%2fpasswd", "/../../etc/passwd", "/api/../" + name,
                "/static/" + name, "/api/status/../../../etc/passwd"):
        r = c.get(bad)
        assert r.status_code == 404 and "root:" not in r.text and "SQLite" not in r.text
    # the string comes back as data in JSON; the page writes it with textContent only
    assert c.get("/api/records").json()["y_unit"] == "<script>x</script>"
    assert ".innerHTML" not in page and "insertAdjacentHTML" not in page and "document.write" not in page


def test_a_store_that_is_not_there_is_one_line_at_the_cli(tmp_path):
    r = subprocess.run([sys.executable, "-m", "mixtune", "study", "dashboard", str(tmp_path / "none.db")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "no study store" in r.stderr and "Traceback" not in r.stderr


# ---------------------------------------------------------------------------------- a real browser
def _chromium():
    for name in ("chromium", "chromium-browser", "google-chrome"):
        p = shutil.which(name)
        if p:
            return p
    return None


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def served():
    """Serve a study's page on a free local port (uvicorn in a thread)."""
    import uvicorn

    from mixtune.study.dashboard import create_app

    servers = []

    def serve(path):
        port = _free_port()
        server = uvicorn.Server(uvicorn.Config(create_app(path), host="127.0.0.1", port=port, log_level="warning"))
        t = threading.Thread(target=server.run, daemon=True)
        t.start()
        for _ in range(200):
            if server.started:
                break
            time.sleep(0.05)
        servers.append((server, t))
        return f"http://127.0.0.1:{port}/"
    yield serve
    for server, t in servers:
        server.should_exit = True
        t.join(10)


ARTEFACTS = Path(__file__).resolve().parents[2] / "out" / "dashboard-screenshots"


@pytest.mark.skipif(_chromium() is None, reason="no Chromium on this machine (apt-get install chromium); "
                                                "the browser test needs the system's browser")
def test_the_page_in_a_real_browser_renders_and_follows_a_tell_from_another_process(tmp_path, served):
    playwright = pytest.importorskip("playwright.sync_api")
    ARTEFACTS.mkdir(parents=True, exist_ok=True)
    states = {}
    for state, d in (("pending", 1), ("queried", 1), ("spent", 1), ("rejected", 1), ("queried", 2)):
        p = tmp_path / f"{state}-{d}d.db"
        make_study(p, state, d, config=_config(d, {("model", "n_mc"): 20})).close()
        states[(state, d)] = p
    args = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
            "--disable-sync", "--no-first-run"]
    with playwright.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=_chromium(), args=args)
        page = browser.new_page(viewport={"width": 1400, "height": 1000})
        errors = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        for (state, d), path in states.items():
            page.goto(served(path))
            page.wait_for_function("document.body.dataset.refreshed", timeout=60_000)
            with Study.open(path) as s:
                best = s.best_dict()
            if best["theta_star"] is not None:
                assert page.locator("#cost-plot .trace").count() >= 2  # the charts hold drawn traces
                shown = json.loads(page.locator("#theta-star").get_attribute("data-theta"))
                assert shown == best["theta_star"]
            with Study.open(path) as s:
                assert page.locator("#experiments tbody tr").count() == len(s.status()["experiments"])
            page.screenshot(path=str(ARTEFACTS / f"{state}-{d}d.png"), full_page=True)
        # the pending study: tell its identification from another process; the page follows within 5 s
        path = states[("pending", 1)]
        page.goto(served(path))
        page.wait_for_function("document.body.dataset.refreshed", timeout=60_000)
        assert page.locator("#experiments tbody tr td:nth-child(3)").first.text_content() == "pending"
        with Study.open(path) as s:
            exp = s.ask()
            u, y = _answer(s, exp)
        data = tmp_path / "ident.csv"
        np.savetxt(data, np.column_stack([u, y]), delimiter=",", header="u,y", comments="", fmt="%.17g")
        r = subprocess.run([sys.executable, "-m", "mixtune", "study", "tell", str(path), "--id", str(exp.id), "--data",
                            str(data)], capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr
        told_at = time.perf_counter()
        page.wait_for_function("document.querySelector('#experiments tbody tr td:nth-child(3)').textContent === 'told'",
                               timeout=5_000)
        waited = time.perf_counter() - told_at
        page.wait_for_function("document.getElementById('theta-star').dataset.theta !== undefined", timeout=30_000)
        page.screenshot(path=str(ARTEFACTS / "after-tell.png"), full_page=True)
        browser.close()
    assert waited < 5.0 and not errors, errors


def test_binding_beyond_this_machine_warns_that_the_page_has_no_authentication(tmp_path):
    path = tmp_path / "s.db"
    make_study(path, "new").close()
    port = _free_port()
    proc = subprocess.Popen([sys.executable, "-m", "mixtune", "study", "dashboard", str(path), "--host", "0.0.0.0",
                             "--port", str(port)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        import httpx2

        for _ in range(300):
            try:
                if httpx2.get(f"http://127.0.0.1:{port}/api/version", timeout=1).status_code == 200:
                    break
            except httpx2.HTTPError:
                time.sleep(0.1)
        else:
            pytest.fail("the dashboard did not start")
    finally:
        proc.terminate()
        out, err = proc.communicate(timeout=30)
    assert "no authentication" in err and "0.0.0.0" in err and f":{port}/" in out
