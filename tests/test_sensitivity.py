"""The sensitivity study of auto's constants: the overrides, the median's standard error, one pair."""

import numpy as np
import pytest

import mixtune.checks as checks
import mixtune.evidence as evidence
import mixtune.strategies.safe as safe
from mixtune.checks import ModelChecks
from mixtune.errors import MixtuneError
from mixtune.experiments import sensitivity
from mixtune.experiments.sensitivity import (CONSTANTS, SensitivityConfig, default_value, median_standard_error,
                                             option_values, overridden)
from mixtune.experiments.suite import SuiteConfig, framed_pair


def test_an_override_reaches_every_module_that_reads_the_constant_and_is_undone():
    assert safe.default_n_mb(200, 50) == 50  # 200 = 50 + 3 x 50
    with overridden({"AUTO_SPLIT": 2 * default_value("AUTO_SPLIT")}):
        assert safe.default_n_mb(200, 50) == 100  # half of it: 100 + 2 x 50
    assert safe.default_n_mb(200, 50) == 50
    c = ModelChecks(misfit=0.3, cost_p=0.5, simulation_p=0.5, gain=1.0, gain_p=0.5, p=0.5)
    assert c.rejected
    with overridden({"MAX_MISFIT": 0.4}):
        assert not c.rejected and checks.MAX_MISFIT == evidence.MAX_MISFIT == safe.MAX_MISFIT == 0.4
    assert c.rejected and checks.MAX_MISFIT == evidence.MAX_MISFIT == safe.MAX_MISFIT == 0.2
    with pytest.raises(KeyError), overridden({"MAX_MISFIT": 0.1, "NOT_A_CONSTANT": 1.0}):
        pass
    assert checks.MAX_MISFIT == 0.2  # restored after the failure too


def test_an_option_constant_is_passed_to_the_strategy_not_set_on_a_module():
    values = {"check_level": 0.1, "MISFIT_GAIN": 1.0}
    assert option_values(values) == {"check_level": 0.1}
    assert default_value("check_level") == 0.05 and CONSTANTS["check_level"].modules is None


def test_the_bootstrap_standard_error_of_a_median_matches_its_asymptotic_value():
    x = np.random.default_rng(0).standard_normal(400)
    # the median of n normal draws has sd sqrt(pi / 2) / sqrt(n)
    assert median_standard_error(x) == pytest.approx(np.sqrt(np.pi / 2 / 400), rel=0.2)
    assert median_standard_error(np.ones(30)) == 0.0


def test_bad_configs_name_the_problem():
    with pytest.raises(MixtuneError, match="unknown constants"):
        SensitivityConfig(constants=("SPLIT",)).check()
    with pytest.raises(MixtuneError, match="check_level x 30"):
        SensitivityConfig(factors=(30.0,), constants=("check_level",)).check()
    with pytest.raises(MixtuneError, match="positive"):
        SensitivityConfig(factors=(0.0,)).check()
    with pytest.raises(MixtuneError, match="INDEPENDENCE_LEVEL x 40"):
        SensitivityConfig(factors=(40.0,), constants=("INDEPENDENCE_LEVEL",)).check()
    with pytest.raises(MixtuneError, match="CROSS_CORRELATION_LAGS x 0.01 = 0.25 leaves no lag"):
        SensitivityConfig(factors=(0.01,), constants=("CROSS_CORRELATION_LAGS",)).check()


def test_an_integer_constant_stays_an_integer_when_halved():
    with overridden({"CROSS_CORRELATION_LAGS": 0.5 * default_value("CROSS_CORRELATION_LAGS")}):
        assert evidence.CROSS_CORRELATION_LAGS == 12 and isinstance(evidence.CROSS_CORRELATION_LAGS, int)
    assert evidence.CROSS_CORRELATION_LAGS == 25


def test_the_unperturbed_variant_is_the_suites_auto_and_a_changed_split_changes_the_run():
    seq = np.random.SeedSequence([0, 22]).spawn(1)[0]
    config = SensitivityConfig(pairs=1, n_mc=50, factors=(2.0,), constants=("AUTO_SPLIT",))
    out = sensitivity._one_pair((config, 0, "right", seq))
    suite_auto = framed_pair(SuiteConfig(n_mc=50), 0, "right", np.random.SeedSequence([0, 22]).spawn(1)[0]).run("auto")
    base, doubled = out["runs"]
    assert base["constant"] is None and base["regret"] == suite_auto["regret"]
    assert doubled["constant"] == "AUTO_SPLIT" and doubled["factor"] == 2.0
    assert doubled["regret"] != base["regret"]
    assert safe.AUTO_SPLIT == 0.25


def test_the_cli_refuses_bad_options_in_one_line(tmp_path):
    # the config's own errors are tested above; here the CLI's parsing and its exit
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "mixtune", "reproduce", "sensitivity", "--factors", "a", "--out",
                        str(tmp_path / "s")], capture_output=True, text=True)
    assert r.returncode == 2 and "--factors 'a'" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "s").exists()
