import json

import numpy as np
import pytest

from mixtune.experiments.controllers import TASKS, ControllersConfig, run_controllers, true_cost, true_optimum

from .conftest import cli_here


def test_the_true_pi_optimum_is_the_minimum_of_a_dense_grid_and_interior():
    task = TASKS["pi"]
    theta, j = true_optimum(task)
    lo, hi = np.array(task.box).T
    g1, g2 = np.meshgrid(np.linspace(lo[0], hi[0], 161), np.linspace(lo[1], hi[1], 161), indexing="ij")
    grid = true_cost(task, np.column_stack([g1.ravel(), g2.ravel()]))
    assert j <= grid.min() + 1e-9 and j >= grid.min() - 0.01  # the grid's spacing bounds what it can miss
    assert np.all(theta > lo + 0.01) and np.all(theta < hi - 0.01)  # the box holds the optimum inside
    assert true_cost(task, np.zeros(2))[0] > 5 * j  # the open loop (the safe point) is far from it


def test_one_run_writes_the_regret_and_the_contour(tmp_path):
    res = run_controllers(ControllersConfig(task="pi", runs=1, n_mc=50, strategies=("model-based", "auto")), tmp_path / "c")
    for name in ("model-based", "auto"):
        s = res["strategies"][name]
        assert len(s["theta_star"]) == 1 and len(s["theta_star"][0]) == 2
        assert s["regret"][0] >= -1e-9  # nothing beats the true optimum
    assert res["strategies"]["model-based"]["queries"] == [[]]
    assert 1 <= len(res["strategies"]["auto"]["queries"][0]) <= 3 and res["strategies"]["auto"]["unsafe_queries"] == 0
    saved = json.loads((tmp_path / "c" / "results.json").read_text())
    assert saved["theta_opt"] == res["theta_opt"]
    assert (tmp_path / "c" / "regret.png").exists() and (tmp_path / "c" / "contour.png").exists()


def test_cli_refuses_an_unknown_task(tmp_path):
    r = cli_here("reproduce", "controllers", "--task", "lqr", "--out", tmp_path / "x")
    assert r.returncode == 2 and "--task 'lqr'" in r.stderr
    assert not (tmp_path / "x").exists()


@pytest.mark.slow
def test_one_cartpole_run_tunes_lqr_weights_with_the_design_simulator(tmp_path, monkeypatch):
    from dataclasses import replace

    import mixtune.experiments.controllers as C

    monkeypatch.setitem(C.TASKS, "cartpole", replace(C.TASKS["cartpole"], n_true=50))
    res = run_controllers(ControllersConfig(task="cartpole", runs=1, n_mc=20), tmp_path / "c")
    assert res["settings"]["N_tot"] == 500 and res["settings"]["L"] == 100
    assert res["strategies"]["model-based"]["queries"] == [[]]  # the simulator alone
    assert len(res["strategies"]["bo-plant"]["queries"][0]) == 5 and len(res["strategies"]["auto"]["queries"][0]) == 5
    assert res["strategies"]["auto"]["unsafe_queries"] == 0
    for s in res["strategies"].values():
        assert s["regret"][0] > -0.05  # the true cost is a Monte Carlo mean of 50 runs here
    assert (tmp_path / "c" / "contour.png").exists()
