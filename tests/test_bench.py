import json
import subprocess
import sys

import numpy as np

from mixtune.bench import Figure
from mixtune.bench.sysid import textbook_tc_fit
from mixtune.experiments.sweep import tune_malloc
from mixtune.sysid import FIR


def test_figure_target_and_ratio_fields():
    assert Figure("b", "t", 0.08, "s", target=0.1).met is True
    assert Figure("b", "t", 0.12, "s", target=0.1).met is False
    assert Figure("b", "speed-up", 1.9, "x", target=1.8, target_is_max=False).met is True
    assert Figure("b", "plain", 1.0, "s").met is None
    d = Figure("b", "t", 0.5, "s", "peer", 1.0, 2.0, 1.0).as_dict()
    assert d["met"] is True and d["ratio"] == 2.0 and d["peer"] == "peer"


def test_textbook_peer_reaches_the_same_likelihood_as_the_estimator(rng):
    u = rng.standard_normal(400)
    y = np.convolve(u, np.r_[0, 0.85 ** np.arange(1, 31)])[:400] + 0.3 * rng.standard_normal(400)
    lml_own, lam, beta = textbook_tc_fit(u, y, 30)
    m = FIR(n=30, kernel="tc").fit(u, y)
    # the same estimator: at the peer's optimum (exact likelihood) ours is at least as good, and close to it
    lml_peer = FIR(n=30, kernel="tc", hyperparameters={"lambda": lam, "beta": beta}).fit(u, y).log_marginal_likelihood_
    assert m.log_marginal_likelihood_ >= lml_peer - 1e-6
    np.testing.assert_allclose(lml_own, lml_peer, atol=1e-3)  # the peer's value carries a small jitter
    np.testing.assert_allclose(m.log_marginal_likelihood_, lml_peer, atol=1e-2)
    np.testing.assert_allclose([m.hyperparameters_["beta"]], [beta], rtol=1e-2)


def test_tune_malloc_sets_the_glibc_thresholds_once():
    if sys.platform.startswith("linux"):
        assert tune_malloc() is True and tune_malloc() is True


def test_cli_bench_writes_every_figure_and_refuses_to_overwrite(tmp_path):
    out = tmp_path / "b.json"
    cmd = [sys.executable, "-m", "mixtune", "bench", "--only", "sysid-speed", "--out", str(out)]
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    res = json.loads(out.read_text())
    names = [f["name"] for f in res["figures"]]
    assert any(n.startswith("TC FIR fit") for n in names) and res["full"] is False and res["machine"]["cores"] >= 1
    tc = next(f for f in res["figures"] if f["name"].startswith("TC FIR fit"))
    assert tc["peer_value"] > 0 and np.isclose(tc["ratio"], tc["peer_value"] / tc["value"])
    assert tc["notes"]["log_ml"] >= tc["notes"]["log_ml_peer"] - 1e-6
    before = out.read_text()
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 2 and "--out" in r.stderr and "--force" in r.stderr and "Traceback" not in r.stderr
    assert out.read_text() == before
    r = subprocess.run([sys.executable, "-m", "mixtune", "bench", "--only", "nonsense", "--out", str(tmp_path / "c.json")],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "nonsense" in r.stderr and not (tmp_path / "c.json").exists()
