"""The model checks: Fisher's combination, the one rejection rule, the misfit."""

import math
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from mixtune.checks import MAX_MISFIT, CheckBy, ModelChecks, misfit_of


def fisher_closed_form(ps):
    """The chi-square(2k) tail of -2 sum log p in closed form: exp(-x/2) sum_{j<k} (x/2)^j / j!."""
    half = -sum(math.log(p) for p in ps)
    return math.exp(-half) * sum(half**j / math.factorial(j) for j in range(len(ps)))


@pytest.mark.parametrize("ps", [(1.0, 1.0, 1.0), (0.05, 0.05, 0.05), (0.5, 1e-4, 0.9), (0.2, 0.3, 0.01)])
def test_fisher_s_combination_equals_its_closed_form(ps):
    c = ModelChecks.combine(0.0, ps[0], ps[1], 0.1, ps[2])
    assert c.p == pytest.approx(fisher_closed_form(ps), rel=1e-10)


def test_one_rule_rejects_a_model_that_misses_its_data_or_that_the_queries_contradict():
    ok = ModelChecks.combine(0.05, 0.6, 0.4, 0.02, 0.7)
    assert not ok.rejected
    assert replace(ok, misfit=MAX_MISFIT + 1e-9).rejected  # misses its own data, whatever the queries say
    low = replace(ok, p=0.02)
    assert low.rejected and not replace(low, level=0.01).rejected  # the level is the strategy's
    # judged by the cost check alone, a small Fisher p does not reject, a small cost p does
    assert not replace(low, by=CheckBy.COST).rejected and replace(ok, cost_p=0.001, by=CheckBy.COST).rejected
    d = low.to_dict()
    assert d["rejected"] is True and d["by"] == "trajectory" and ModelChecks.from_dict(d) == low


def test_the_misfit_is_the_residual_beyond_the_noise_over_the_output_sd():
    rng = np.random.default_rng(0)
    records = [SimpleNamespace(y=rng.standard_normal(400) * 2.0) for _ in range(2)]
    vy = np.var(np.concatenate([r.y for r in records]))
    est = SimpleNamespace(output_noise_variance_=0.5)
    assert misfit_of(est, records) == pytest.approx(np.sqrt(0.5 / vy))
    assert misfit_of(est, records, noise_variance=0.3) == pytest.approx(np.sqrt(0.2 / vy))
    assert misfit_of(est, records, noise_variance=0.9) == 0.0  # no model error below the noise floor
    assert misfit_of(est, [SimpleNamespace(y=np.ones(10))]) == 0.0  # a constant output


def test_the_veto_weight_is_the_bayes_factor_bound_of_the_p_value():
    from mixtune.checks import veto_weight

    # B(p) = -e p ln p below 1/e (Sellke, Bayarri and Berger 2001): closed forms
    assert veto_weight(0.05) == pytest.approx(-np.e * 0.05 * np.log(0.05)) == pytest.approx(0.4072, abs=1e-4)
    assert veto_weight(1e-3) == pytest.approx(0.018777, rel=1e-4)
    assert veto_weight(np.exp(-1.0)) == 1.0 and veto_weight(0.9) == 1.0 and veto_weight(0.0) == 0.0
    p = np.logspace(-300, np.log10(np.exp(-1.0)), 400)
    w = np.array([veto_weight(x) for x in p])
    assert np.all(np.diff(w) > 0) and w[-1] == pytest.approx(1.0)  # continuous at 1/e, monotone
    with pytest.raises(ValueError, match="probability"):
        veto_weight(float("nan"))
    c = ModelChecks.combine(0.0, 1e-4, 1e-4, 0.0, 1e-4)
    assert c.rejected and c.veto_weight == pytest.approx(veto_weight(c.p))
    assert ModelChecks.combine(0.0, 0.6, 0.7, 0.0, 0.8).veto_weight == 1.0


def test_a_band_that_overflowed_is_null_in_json():
    import json

    from mixtune.asktell import Recommendation

    rec = Recommendation(theta_star=np.array([0.1]), predicted_cost=2.0, band=(1.5, float("inf")), surrogate=None,
                         evidence=None)
    text = json.dumps(rec.to_dict(), allow_nan=False)  # strict JSON: no Infinity
    assert json.loads(text)["band"] == [1.5, None]
