import json
import subprocess
import sys

import pytest

from mixtune.errors import MixtuneError

from mixtune.experiments.prototype import PrototypeConfig, run_prototype, true_optimum
from mixtune.problem import TuningProblem

from .conftest import cli_here


def test_true_optimum_matches_spec():
    th, j = true_optimum(TuningProblem())
    assert abs(th - 0.131) < 0.002 and abs(j - 8.014) < 0.002


def test_same_seed_gives_the_same_results(tmp_path):
    cfg = PrototypeConfig(runs=1, seed=5, n_mc=30)
    a = run_prototype(cfg, tmp_path / "a")
    b = run_prototype(cfg, tmp_path / "b")
    for r in (a, b):
        r["settings"].pop("wall_time_s")
        r.pop("out_dir")
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
    c = run_prototype(PrototypeConfig(runs=1, seed=6, n_mc=30), tmp_path / "c")
    assert c["strategies"]["mixed-3"]["theta_star"] != a["strategies"]["mixed-3"]["theta_star"]
    for name in ("fig_5_3_true_cost.png", "fig_5_4_reconstructions.png", "fig_5_5_boxplot.png"):
        assert (tmp_path / "a" / name).stat().st_size > 10_000
    with pytest.raises(MixtuneError, match="already holds the complete results"):
        run_prototype(cfg, tmp_path / "a")


def test_reproduce_cli_schema_and_errors(tmp_path):
    out = tmp_path / "p"
    r = subprocess.run([sys.executable, "-m", "mixtune", "reproduce", "prototype", "--runs", "1", "--mc", "20", "--out", str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    d = json.loads((out / "results.json").read_text())
    assert d["experiment"] == "prototype" and d["settings"]["N_tot"] == 200 and d["settings"]["runs"] == 1
    assert set(d["strategies"]) == {"model-based", "mixed-1", "mixed-2", "mixed-3", "model-free", "auto"}
    assert d["strategies"]["mixed-1"]["n_mb"] == 150 and len(d["strategies"]["mixed-1"]["true_cost"]) == 1
    assert min(min(s["true_cost"]) for s in d["strategies"].values()) >= d["j_opt"] - 1e-9
    assert all(s["band_coverage"] in (0.0, 1.0) for s in d["strategies"].values())  # of 1 run
    assert "band" in r.stdout  # the table's last column (rich wraps its header at 80 columns)
    for args, msg in ((["--workers", "0"], "--workers"), (["--mc", "1"], "--mc"), (["--mb-noise", "x"], "--mb-noise"),
                      (["--grid-points", "1"], "grid_points")):
        r = cli_here("reproduce", "prototype", "--out", tmp_path / "q", *args)
        assert r.returncode == 2 and msg in r.stderr and not (tmp_path / "q").exists()
    r = cli_here("cost", "--theta", "0.13")
    assert r.returncode == 0 and "J=8.014" in r.stdout


def test_reproduce_moments_cli(tmp_path):
    out = tmp_path / "m"
    r = subprocess.run([sys.executable, "-m", "mixtune", "reproduce", "moments", "--mc", "2000", "--out", str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    d = json.loads((out / "results.json").read_text())
    assert d["experiment"] == "moments" and d["theta"] == [-1.0, -0.5, 0.0, 1.0]
    for key in ("gaussian", "second_order"):
        assert len(d[key]["ks"]) == 4 and len(d[key]["w1"]) == 4
    i0 = d["theta"].index(0.0)
    assert d["second_order"]["mean"][i0] == pytest.approx(11.0) and d["second_order"]["var"][i0] == pytest.approx(4.2)
    assert abs(d["mc"]["mean"][i0] - 11.0) < 0.2
    assert (out / "fig_5_1_gaussian.png").exists() and (out / "fig_5_2_chi2.png").exists()
    r = cli_here("reproduce", "moments", "--mc", "3", "--out", tmp_path / "x")
    assert r.returncode == 2 and "n_mc" in r.stderr


@pytest.mark.slow
def test_reproduce_baselines_cli_smoke(tmp_path):
    """PILCO, REINFORCE and BO against the best mixed split, one run through the CLI (slow: 35 s)."""
    out = tmp_path / "b"
    r = subprocess.run([sys.executable, "-m", "mixtune", "reproduce", "baselines", "--runs", "1", "--budget", "100", "--mc", "50",
                        "--curve-runs", "1", "--curve-budget", "150", "--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    d = json.loads((out / "results.json").read_text())
    assert set(d["strategies"]) == {"pilco", "reinforce", "bo-plant", "mixed-best"}
    assert all(len(s["true_cost"]) == 1 and s["true_cost"][0] >= d["j_opt"] - 1e-9 for s in d["strategies"].values())
    assert len(d["reinforce_learning_curve"]["median_true_cost"]) == 3
    assert (out / "fig_baselines_boxplot.png").exists()


def test_reproduce_baselines_refuses_bad_options_in_one_line(tmp_path):
    for args, msg in ((["--budget", "40"], "allows no query"), (["--runs", "0"], "--runs")):
        r = cli_here("reproduce", "baselines", "--out", tmp_path / "x", *args)
        assert r.returncode == 2 and msg in r.stderr
    r = cli_here("reproduce", "pilco-pendulum", "--seeds", "0", "--out", tmp_path / "y")
    assert r.returncode == 2 and "--seeds" in r.stderr
