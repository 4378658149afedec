"""The two-tank rig of `mixtune reproduce rig`: its physics, its true cost, one study through the CLI."""

import json

import numpy as np
import pytest

from mixtune.experiments.rig import CoupledTanks, RigConfig, rig_config_text, run_rig, true_cost
from mixtune.study import parse_config


def test_the_rig_rests_at_its_operating_point_and_the_pump_clips():
    rig = CoupledTanks(noise_sd=0.0)
    h1, h2 = rig.rest
    assert abs(h1 - 0.8) < 0.01 and h2 == rig.y_offset
    u, y = rig.identify(np.full(50, rig.u_offset), np.random.default_rng(0))
    np.testing.assert_allclose(y, h2, rtol=1e-12)  # at rest it stays at rest
    u, y = rig.identify(np.r_[np.full(30, 25.0), np.full(30, -3.0)], np.random.default_rng(0))
    assert u.max() == rig.u_max and u.min() == 0.0  # what the pump applied
    assert np.all(np.diff(y[1:31]) > 0) and np.all(np.diff(y[33:45]) < 0)  # fills at full pump, drains when off
    assert y[-1] == 0.0  # and runs empty
    # the steady state of a constant input is (k u / c)^2: a nonlinear gain, not a linear model's
    u_hi = rig.u_offset * 1.25
    _, y = rig.identify(np.full(2000, u_hi), np.random.default_rng(0))
    assert abs(y[-1] - (rig.k * u_hi / rig.c2) ** 2) < 1e-6


def test_the_true_cost_of_the_open_loop_in_closed_form():
    """theta = 0 holds the pump at u_offset: the level stays at rest, and each window sums T
    stage costs of E[(y0 + e - r)^2] = (y0 - r)^2 + sd^2."""
    rig, config = CoupledTanks(), RigConfig(truth_runs=4000)
    noise = rig.noise_sd * np.random.default_rng(1).standard_normal((config.truth_runs, config.L))
    j = true_cost(rig, config, np.zeros((1, 2)), noise)[:, 0]
    exact = config.T * ((rig.y_offset - config.setpoint) ** 2 + rig.noise_sd**2)
    assert abs(j.mean() - exact) < 4 * j.std() / np.sqrt(j.size)
    # the PI near the optimum does far better, and the same noise gives the same cost
    j2 = true_cost(rig, config, np.array([[8.7, 0.24]]), noise)
    assert j2.mean() < 0.1 * j.mean()
    np.testing.assert_array_equal(j2, true_cost(rig, config, np.array([[8.7, 0.24]]), noise))


def test_the_rig_s_config_is_a_valid_study_in_raw_units():
    rig, config = CoupledTanks(), RigConfig()
    cfg = parse_config(__import__("tomllib").loads(rig_config_text(config, rig, "auto")))
    p = cfg.problem()
    assert p.output_limits == (config.output_low - rig.y_offset, config.output_high - rig.y_offset)
    assert p.identification_input.kind == "prbs" and p.identification_input.low == -rig.u_offset
    np.testing.assert_allclose(p.reference_signal(), config.setpoint - rig.y_offset)


@pytest.mark.slow
def test_one_study_through_the_cli(tmp_path):
    """The experiment's driver, a study through the CLI end to end (slow: a new process per command)."""
    config = RigConfig(seeds=1, n_tot=60, n_mc=20, truth_runs=20, strategies=("model-free",))
    res = run_rig(config, tmp_path / "rig")
    assert (tmp_path / "rig" / "rig.png").stat().st_size > 10_000
    saved = json.loads((tmp_path / "rig" / "results.json").read_text())
    run, = saved["runs"]
    assert len(run["queries"]) == 1 and len(run["times"]["tell"]) == 1  # one query of L = 60
    assert run["regret"] >= -3 * run["regret_se"] and np.isfinite(run["regret"])
    assert saved["summary"]["model-free"]["n"] == 1 and res["cli_seconds"]["tell"]["n"] == 1
