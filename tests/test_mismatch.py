"""Plants whose model is wrong, and the mismatch experiment."""

import json
from dataclasses import replace
import subprocess
import sys

import numpy as np
import pytest

from mixtune.closed_loop import simulate
from mixtune.errors import MixtuneError
from mixtune.experiments.mismatch import CASES, MismatchConfig, TrueCost, cost_limit, run_mismatch
from mixtune.plants import PROTOTYPE_A, PROTOTYPE_B, DriftingPlant, HammersteinPlant, LTIPlant, Saturation
from mixtune.policies import ThesisIntegrator
from mixtune.problem import TuningProblem


def test_the_actuator_clips_what_the_plant_receives_not_what_the_policy_holds():
    pol, L = ThesisIntegrator(), 30
    tr = simulate(PROTOTYPE_B, PROTOTYPE_A, pol, [[0.4]], L, 1.0, actuator=Saturation(-0.3, 0.3))
    # the same loop written out sample by sample
    b, a = np.array(PROTOTYPE_B), np.array(PROTOTYPE_A)
    y, u, ua = np.zeros(L), np.zeros(L), np.zeros(L)
    for t in range(L):
        y[t] = sum(b[j] * ua[t - j] for j in range(1, len(b)) if t - j >= 0) - sum(
            a[i] * y[t - i] for i in range(1, len(a)) if t - i >= 0)
        u[t] = 0.4 * ((u[t - 1] if t else 0.0) + 1.0 - y[t])
        ua[t] = np.clip(u[t], -0.3, 0.3)
    np.testing.assert_allclose(tr.y[0], y, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(tr.u[0], u, rtol=1e-12, atol=1e-12)
    assert np.abs(u).max() > 0.3  # the policy's own input is not clipped (no anti-windup)


def test_monte_carlo_return_matches_the_exact_cost_when_the_actuator_never_clips():
    spec, pol = TuningProblem().spec, ThesisIntegrator()
    wide = HammersteinPlant(PROTOTYPE_B, PROTOTYPE_A, Saturation(-1e9, 1e9), noise_variance=0.01)
    th = np.array([0.0, 0.1, 0.15])
    mean, se = wide.monte_carlo_return(pol, th, spec, n_runs=3000, seed=1)
    exact = LTIPlant(PROTOTYPE_B, PROTOTYPE_A, 0.01).expected_return(pol, th, spec)
    assert np.all(np.abs(mean - exact) < 4 * se)
    with pytest.raises(MixtuneError, match="no closed-form"):
        wide.expected_return(pol, th, spec)
    with pytest.raises(MixtuneError, match="low < high"):
        Saturation(0.3, -0.3)


def test_a_saturating_actuator_moves_the_optimum_to_the_edge():
    case = CASES["saturation"]
    true = TrueCost(case, case.problem(), n_grid=51, n_runs=500)
    theta, j = true.optimum()
    assert theta == 0.5 and j < 5.5 and not true.exact and true.se.max() < 0.05
    # identification sees the clip too
    plant = case.plant(random_state=0)
    u = np.array([1.0, -1.0, 0.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(plant.identify(u), LTIPlant(PROTOTYPE_B, PROTOTYPE_A, 0.01, 0).identify(0.3 * u))


def test_sampled_models_behind_a_declared_actuator_cost_what_the_clipped_loop_costs():
    from mixtune.estimate import model_based_cost
    from mixtune.sysid import ARX, ModelSamples

    spec, pol, act = TuningProblem().spec, ThesisIntegrator(), Saturation(-0.3, 0.3)
    # noise-free data: ARX(4,4) recovers the prototype exactly; three copies of it as "samples"
    u = np.random.default_rng(0).standard_normal(400)
    est = ARX(na=4, nb=4, nk=1, kernel=None).fit(u, LTIPlant(PROTOTYPE_B, PROTOTYPE_A).identify(u))
    est_like = ModelSamples(np.tile(est.parameters_, (3, 1)), est.orders_)
    th = np.array([0.1, 0.3, 0.5])
    clipped = model_based_cost(est_like, pol, th, spec, 1.0, actuator=act).mean
    noise_free = HammersteinPlant(PROTOTYPE_B, PROTOTYPE_A, act, 0.0).monte_carlo_return(pol, th, spec, 2, seed=0)[0]
    np.testing.assert_allclose(clipped, noise_free, rtol=1e-10)
    linear = model_based_cost(est_like, pol, th, spec, 1.0).mean
    assert linear[2] > 1e3 * clipped[2]  # the linear loop at theta = 0.5 diverges; the clipped one does not
    with pytest.raises(MixtuneError, match="with an actuator use noise='none'"):
        model_based_cost(est_like, pol, th, spec, 1.0, noise="exact", actuator=act)


def test_told_the_actuator_s_limits_the_model_finds_the_optimum_at_the_edge():
    """The saturation case's plant, identified from what it received (``actuator(u)``) and
    simulated behind the same clip: the model-based optimum moves towards the edge of Theta with the
    true one (regret under 2 %), where the linear model's stays near the local minimum (over 30 %)."""

    from mixtune.strategies import FixedSplit
    from mixtune.study import Study

    case = CASES["saturation"]
    base = replace(case.problem(n_mc=200), grid=np.linspace(0.0, 0.5, 51))
    told = replace(base, actuator=case.actuator, mb_noise="none")
    from scipy.signal import lfilter

    impulse = np.zeros(30)
    impulse[0] = 1.0
    g = lfilter(PROTOTYPE_B, PROTOTYPE_A, impulse)
    found, error = {}, {}
    for name, problem in (("linear", base), ("told", told)):
        strategy = FixedSplit(problem, 0, seed=0)
        with Study.simulated(strategy) as study:
            found[name] = float(study.optimize(case.plant(np.random.default_rng(1)), progress=False).theta_star[0])
            est = strategy.model_evidence(study.history()).estimator
        error[name] = np.linalg.norm(est.impulse_response(30) - g) / np.linalg.norm(g)
    # identified from what the plant received, the linear part is recovered (0.10 against 0.38)
    assert error["told"] < 0.15 < 0.3 < error["linear"]
    true = TrueCost(case, base, n_grid=51, n_runs=500)
    j_opt = true.optimum()[1]
    regret = {k: float(true(v)[0]) / j_opt - 1 for k, v in found.items()}
    assert found["told"] > 0.4 and regret["told"] < 0.02 and found["linear"] < 0.3 and regret["linear"] > 0.3
    with pytest.raises(MixtuneError, match="set mb_noise='none'"):
        replace(base, actuator=case.actuator)
    with pytest.raises(MixtuneError, match="must be callable"):
        replace(told, actuator=0.3)
    with pytest.raises(MixtuneError, match="--case saturation"):
        MismatchConfig(case="drift", strategies=("auto-limits",)).check()


def test_auto_finds_the_actuator_s_limits_it_was_not_told():
    """find_limits: the linear model misses the saturation case's identification data, the
    marginal likelihood finds the clip (after a second record: the first one's evidence is
    suggestive), and the model behind it puts theta* near the edge."""
    from mixtune.acquisition import Safety
    from mixtune.strategies import SafeOptions, SafeSequential
    from mixtune.study import Study

    case = CASES["saturation"]
    problem = case.problem(n_mc=200)
    safety = Safety(safe_theta=(0.0,), limit=cost_limit(case, problem))
    out, kinds = {}, {}
    for find in (False, True):
        strategy = SafeSequential(problem, options=SafeOptions(find_limits=find), safety=safety, seed=1)
        with Study.simulated(strategy) as study:
            out[find] = study.optimize(case.plant(1), progress=False)
            kinds[find] = [r.kind for r in study.history()]
    assert out[False].input_limits is None and "input_limits" not in out[False].to_dict()
    assert out[False].theta_star[0] < 0.3
    assert kinds[False][:2] == ["identify", "query"] and kinds[True][:3] == ["identify", "identify", "query"]
    np.testing.assert_allclose(out[True].input_limits, (-0.3, 0.3), atol=0.08)
    assert out[True].theta_star[0] > 0.4 and out[True].to_dict()["input_limits"] == out[True].input_limits


def test_a_drifting_plant_is_identified_nominal_and_queried_with_the_new_gain():
    d = DriftingPlant(PROTOTYPE_B, PROTOTYPE_A, gain=1.3, noise_variance=0.0)
    nominal = LTIPlant(PROTOTYPE_B, PROTOTYPE_A)
    u = np.random.default_rng(0).standard_normal(40)
    np.testing.assert_allclose(d.identify(u), nominal.identify(u))
    pol = ThesisIntegrator()
    np.testing.assert_allclose(d.run(pol, [0.1], 30).y, LTIPlant(1.3 * np.array(PROTOTYPE_B), PROTOTYPE_A).run(pol, [0.1], 30).y)
    assert cost_limit(CASES["drift"], TuningProblem()) == pytest.approx(2 * 10.1)


def test_the_mismatch_experiment_writes_results_and_figures(tmp_path):
    cfg = MismatchConfig(case="arx22", runs=2, n_mc=50, strategies=("model-based", "model-free", "auto"))
    res = run_mismatch(cfg, tmp_path / "mm")
    doc = json.loads((tmp_path / "mm" / "results.json").read_text())
    assert set(doc["strategies"]) == {"model-based", "model-free", "auto"}
    for s in doc["strategies"].values():
        assert len(s["regret"]) == 2 and min(s["regret"]) >= -1e-9
    # regrets are the true costs of theta* over the optimum
    j = np.array(doc["strategies"]["auto"]["true_cost"])
    np.testing.assert_allclose(doc["strategies"]["auto"]["regret"], j / doc["j_opt"] - 1)
    assert doc["strategies"]["auto"]["unsafe_queries"] == 0
    assert len(doc["strategies"]["model-free"]["queries"][0]) == 4
    assert doc["strategies"]["auto"]["limits_found"] == [None, None]  # auto is not asked to find limits
    for png in ("regret.png", "example.png"):
        assert (tmp_path / "mm" / png).stat().st_size > 10_000
    assert res["out_dir"] == str(tmp_path / "mm")
    with pytest.raises(MixtuneError, match="unknown case"):
        MismatchConfig(case="wrong").check()
    with pytest.raises(MixtuneError, match="unknown strategies"):
        MismatchConfig(strategies=("auto", "best")).check()


def test_a_sweep_driven_through_a_study_file_gives_theta_star_of_one_in_memory_to_the_last_digit(tmp_path):
    """Every ask and every tell on a store opened again, the strategy built again and reading what the
    earlier tells kept: the queries, theta* and the band of the in-memory run. ``auto`` replaces
    ARX(2,2) by the flexible reference (its kept curves are the reference's), ``auto-declared``
    keeps ARX(2,2) and queries on."""
    cfg = MismatchConfig(case="arx22", runs=1, n_mc=50, strategies=("auto", "auto-declared", "safeopt"))
    memory = run_mismatch(cfg, tmp_path / "memory")
    stored = run_mismatch(replace(cfg, through_store=True), tmp_path / "stored")
    assert stored["settings"]["through_store"] and not memory["settings"]["through_store"]
    for name in cfg.strategies:
        m, s = memory["strategies"][name], stored["strategies"][name]
        assert len(m["queries"][0]) >= (1 if name == "auto" else 2)
        assert (m["theta_star"], m["band"], m["queries"]) == (s["theta_star"], s["band"], s["queries"])


def test_the_cli_refuses_an_unknown_case_in_one_line():
    r = subprocess.run([sys.executable, "-m", "mixtune", "reproduce", "mismatch", "--case", "nope"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "--case 'nope' is not a case; choose from prototype, arx22, saturation, drift" in r.stderr.replace("\n", " ")
    r = subprocess.run([sys.executable, "-m", "mixtune", "reproduce", "mismatch", "--strategies", "auto,best"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "--strategies" in r.stderr and "Traceback" not in r.stderr


def test_the_cli_help_names_every_strategy_the_experiment_accepts():
    import re

    import typer

    from mixtune.cli import app
    from mixtune.experiments.mismatch import LIMITS, STRATEGIES, VARIANTS

    cmd = typer.main.get_command(app).commands["reproduce"].commands["mismatch"]
    text = next(p.help for p in cmd.params if p.name == "strategies")
    named = set(re.findall(r"[a-z]+(?:-[a-z0-9]+)*", text.replace("mixed-1..3", "mixed-1 mixed-2 mixed-3")))
    assert set(STRATEGIES + VARIANTS + LIMITS) <= named, set(STRATEGIES + VARIANTS + LIMITS) - named


def test_the_misfit_counts_model_error_not_noise():
    """SafeSequential's misfit is the simulation residual net of a flexible model's noise floor:
    on the saturation case's low-output records a model behind the true limits has a plain
    residual ratio above 0.2 (noise sd 0.1 against an output sd near 0.47) and a misfit near 0;
    ARX(2,2) on the prototype misses its data either way (medians of 8 records of 50 samples:
    0.29 / 0.0 and 1.0 / 1.0; the prototype's right model 0.05 / 0.0)."""
    from mixtune.plants import Saturation
    from mixtune.asktell import Record
    from mixtune.checks import misfit_of as _misfit_of
    from mixtune.strategies import SafeOptions, SafeSequential

    def misfits(case, problem):
        out = []
        for seed in range(8):
            # its cache is keyed by the records' ids; no search for actuator limits: the misfit is the linear model's
            # and the declared model kept: the misfit is the declared model's
            strategy = SafeSequential(problem, options=SafeOptions(find_limits=False, reference_model=False), seed=0)
            rng = np.random.default_rng(seed)
            u = rng.normal(0, case.input_std, 50)
            history = [Record(1, "identify", 50, u, case.plant(rng).identify(u))]
            ev = strategy.model_evidence(history)
            out.append((_misfit_of(ev.estimator, history), ev.misfit))
        return np.median(out, axis=0)

    sat = CASES["saturation"]
    raw, net = misfits(sat, replace(sat.problem(n_mc=20), actuator=Saturation(-0.3, 0.3), mb_noise="none"))
    assert raw > 0.2 and net < 0.1
    raw, net = misfits(CASES["arx22"], CASES["arx22"].problem(n_mc=20))
    assert raw > 0.8 and net > 0.8
    raw, net = misfits(CASES["prototype"], CASES["prototype"].problem(n_mc=20))
    assert raw < 0.1 and net < 0.05
