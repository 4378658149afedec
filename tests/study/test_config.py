import numpy as np
import pytest

from mixtune.errors import MixtuneError
from mixtune.policies import ThesisIntegrator
from mixtune.study import TEMPLATE, load_config, parse_config
from mixtune.problem import TuningProblem
from mixtune.strategies import FixedSplit, SafeSequential

from .conftest import MIXED2, config_dict


def test_the_template_is_the_prototype(tmp_path):
    p = tmp_path / "study.toml"
    p.write_text(TEMPLATE)
    cfg = load_config(p)
    st, ref = cfg.problem(), TuningProblem()
    assert isinstance(st.policy, ThesisIntegrator) and st.n_total == 200 and st.spec == ref.spec
    np.testing.assert_allclose(st.grid, ref.grid)
    np.testing.assert_array_equal(st.box, [[0.0, 0.5]])
    assert st.estimator.get_params() == ref.estimator.get_params()
    strat = cfg.strategy_object(0)
    # the default strategy: a quarter of the budget identifies, three safe queries follow
    assert isinstance(strat, SafeSequential) and strat.name == "auto" and (strat.n_mb, strat.n_queries) == (50, 3)
    assert strat.safety.limit_factor == 2.0 and strat.safety.alpha == 0.05 and strat.options.acquisition == "lcb"
    assert (strat.options.check, strat.options.check_level) == ("trajectory", 0.05)
    costs = parse_config(config_dict({("strategy", "model_check"): "costs", ("strategy", "check_level"): 0.01}))
    assert (costs.strategy_object(0).options.check, costs.strategy_object(0).options.check_level) == ("cost", 0.01)
    mixed = parse_config(config_dict(MIXED2)).strategy_object(0)
    assert isinstance(mixed, FixedSplit) and mixed.name == "mixed-2" and mixed.n_mb == 100


@pytest.mark.parametrize("changes, message", [
    ({("budget", "n_tot"): None}, r"\[budget\] n_tot is missing"),
    ({("strategy", "foo"): 1}, r"\[strategy\] foo is not a known key"),
    ({("task", "T"): "ten"}, r"\[task\] T: Input should be a valid integer"),
    ({("theta", "low"): [0.5], ("theta", "high"): [0.0]}, r"\[theta\]: low must be below high"),
    ({**MIXED2, ("budget", "n_tot"): 120}, r"too small for strategy 'mixed' with 2 queries"),
    ({("strategy", "n_identify"): 10}, r"too small for strategy 'auto'.*needs at least 22"),
    ({("strategy", "n_identify"): 500}, r"n_identify = 500 exceeds the budget"),
    ({("safety", "safe_theta"): [0.7]}, r"\[safety\] safe_theta = \[0.7\] must be a point of the box"),
    ({("safety", "limit_factor"): 0.5}, r"\[safety\] limit_factor: Input should be greater than 1"),
    ({("safety", "alpha"): 2}, r"\[safety\] alpha: Input should be less than or equal to 1"),
    ({**MIXED2, ("strategy", "n_identify"): 50}, r"n_identify applies to strategy 'auto' only"),
    ({("strategy", "name"): "model-free", ("strategy", "acquisition"): None, ("budget", "n_tot"): 40}, "raise n_tot to at least 50"),
    ({("strategy", "name"): "mixed"}, "needs n_queries"),
    ({("strategy", "model_check"): "plant"}, r"\[strategy\] model_check: Input should be 'outputs' or 'costs'"),
    ({("strategy", "check_level"): 1.5}, r"\[strategy\] check_level: Input should be less than 1"),
    ({**MIXED2, ("strategy", "model_check"): "costs"}, r"model_check applies to strategy 'auto' only"),
    ({("policy", "name"): "pid"}, r"has 3 parameter\(s\) but \[theta\] low/high have 1"),
    ({("strategy", "name"): "best"}, r"\[strategy\] name: Input should be"),
    ({("plant", "kind"): "tf", ("plant", "num"): [1.0, 0.5], ("plant", "den"): [1.0, -0.5]}, r"\[plant\]: num\[0\] must be 0"),
    ({("task", "L"): 5}, "must be >= T"),
    ({("model", "input_limits"): [0.3, -0.3]}, r"\[model\]: input_limits = \[0.3, -0.3\] must be \[low, high\]"),
    ({("model", "input_limits"): [-0.3, 0.3], ("model", "mb_noise"): "exact"},
     r'\[model\]: mb_noise = "exact" needs a linear loop; with input_limits leave mb_noise out'),
    ({("model", "input_limits"): [0.3]}, r"\[model\]: input_limits = \[0.3\] must be \[low, high\] \(two numbers\), \"find\" or \"none\""),
    ({("model", "input_limits"): "guess"}, r'\[model\] input_limits: must be \[low, high\] \(two numbers\), "find" or "none" \(got .guess.\)'),
    ({**MIXED2, ("model", "input_limits"): "find"}, r'input_limits = "find" applies to strategy \'auto\' only'),
    ({("strategy", "placement"): "uniform"}, r"\[strategy\] placement is not a known key"),
    ({("model", "grid_points"): 11}, r"\[model\] grid_points applies to the thesis's fixed splits only"),
    ({**MIXED2, ("strategy", "n_queries"): 5}, r"n_queries = 5 queries of L = 50 exceed the budget n_tot = 200"),
])
def test_a_bad_config_is_one_line_naming_the_key(changes, message):
    with pytest.raises(MixtuneError, match=message) as exc:
        parse_config(config_dict(changes), "study.toml")
    assert "\n" not in str(exc.value) and str(exc.value).startswith("study.toml: ")


def test_declared_input_limits_reach_the_model():
    from mixtune.plants import Saturation

    st = parse_config(config_dict({("model", "input_limits"): [-0.3, 0.3]})).problem()
    assert st.actuator == Saturation(-0.3, 0.3) and st.mb_noise == "none"
    assert parse_config(config_dict({})).problem().actuator is None
    assert parse_config(config_dict({})).problem().mb_noise == "exact"
    find = parse_config(config_dict({("model", "input_limits"): "find"}))
    assert find.problem().actuator is None and find.problem().mb_noise == "exact"
    assert find.strategy_object(0).options.find_limits and parse_config(config_dict({})).strategy_object(0).options.find_limits
    linear = parse_config(config_dict({("model", "input_limits"): "none"}))
    assert linear.problem().actuator is None and not linear.strategy_object(0).options.find_limits


def test_files_that_are_not_configs(tmp_path):
    with pytest.raises(MixtuneError, match="does not exist"):
        load_config(tmp_path / "none.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[task\nT = 1")
    with pytest.raises(MixtuneError, match="not valid TOML"):
        load_config(bad)
    with pytest.raises(MixtuneError, match="is a folder"):
        load_config(tmp_path)


def test_a_transfer_function_plant_and_a_bo_strategy():
    cfg = parse_config(config_dict({("strategy", "name"): "bo", ("strategy", "acquisition"): None,
                                      ("plant", "kind"): "tf", ("plant", "num"): [0.0, 0.5], ("plant", "den"): [1.0, -0.5],
                                      ("plant", "noise_variance"): 0.01}))
    plant = cfg.make_plant(random_state=0)
    np.testing.assert_array_equal(plant.num, [0.0, 0.5])
    assert cfg.strategy_object(0).name == "bo-plant"


def test_the_split_is_the_built_strategy_s_and_a_stored_config_of_an_earlier_mixtune_opens():
    from mixtune.study.config import upgrade_stored

    for changes, split in (({}, (50, 3)), (MIXED2, (100, 2)), ({("strategy", "name"): "model-based", ("strategy", "acquisition"): None}, (200, 0)),
                           ({("strategy", "name"): "bo", ("strategy", "acquisition"): None}, (0, 4))):
        built = parse_config(config_dict(changes)).strategy_object(0)
        assert (built.n_planned_identification, built.n_planned_queries) == split
    # an earlier mixtune stored every strategy key with its default, whatever the strategy
    stored = parse_config(config_dict(MIXED2)).model_dump(mode="json")
    stored["strategy"].update(placement="uniform", n_identify=None, acquisition="lcb", surrogates=None,
                              model_check="outputs", check_level=0.05)
    with pytest.raises(MixtuneError):
        parse_config(stored)
    assert parse_config(upgrade_stored(stored)).strategy_object(0).name == "mixed-2"
    stored["strategy"]["check_level"] = 0.01  # not a default: not dropped, still refused
    with pytest.raises(MixtuneError, match="check_level applies to strategy 'auto' only"):
        parse_config(upgrade_stored(stored))


def test_auto_s_model_options_reach_the_strategy():
    """``[strategy] reference_model``, ``gain_correction``, ``noise_correction``, ``pool_queries``,
    ``coloured_noise`` and ``reference_veto`` are auto's :class:`SafeOptions`; a mistyped value is refused in the
    user's words."""
    opts = parse_config(config_dict()).strategy_object(0).options
    assert (opts.reference_model, opts.gain_correction, opts.noise_correction, opts.coloured_noise,
            opts.reference_veto, opts.pool_queries) == (True, True, False, True, True, False)
    assert parse_config(config_dict({("strategy", "pool_queries"): True})).strategy_object(0).options.pool_queries
    cfg = parse_config(config_dict({("strategy", "reference_model"): False, ("strategy", "gain_correction"): False,
                                    ("strategy", "coloured_noise"): False, ("strategy", "noise_correction"): True}))
    opts = cfg.strategy_object(0).options
    assert (opts.reference_model, opts.gain_correction, opts.coloured_noise, opts.noise_correction) == (False, False,
                                                                                                      False, True)
    with pytest.raises(ValueError, match="gain_correction"):
        parse_config(config_dict({("strategy", "gain_correction"): "yes please"}))
