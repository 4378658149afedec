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


def test_the_trust_decision_on_synthetic_evidence_with_a_known_answer():
    """Sampled model curves with a known spread and three queries: queries drawn from the model
    itself are not evidence against it (its veto stays whole in most draws, as often as p >= 1/e
    under the null); queries whose log cost is shifted by a known amount give ``d2 = shift^2 1'S^-1 1``
    (S known) and a veto weight that falls with the shift as B(p) says."""
    from scipy import stats

    from mixtune.checks import veto_weight
    from mixtune.surrogates import SourceData, model_check

    rng = np.random.default_rng(0)
    box, grid = np.array([[0.0, 1.0]]), np.linspace(0.0, 1.0, 11)[:, None]
    curve = 1.0 + grid[:, 0] ** 2
    sd_model, sd_query, q_idx = 0.05, 0.05, np.array([2, 5, 8])
    samples = curve[None, :] + sd_model * rng.standard_normal((4000, 1))  # one shift per sampled model
    S = sd_model**2 * np.ones((3, 3)) + sd_query**2 * np.eye(3)
    kept = 0
    for k in range(200):  # the model is the plant
        q = curve[q_idx] + sd_model * rng.standard_normal() + sd_query * rng.standard_normal(3)
        d = SourceData(box, grid, curve, np.full(11, sd_model**2), grid[q_idx], q, np.full(3, sd_query**2),
                       mb_samples=samples)
        kept += veto_weight(model_check(d)[2]) == 1.0
    assert abs(kept / 200 - (1 - np.exp(-1.0))) < 0.1  # p is uniform under the model: P(p >= 1/e) = 1 - 1/e
    weights = []
    for shift in (0.1, 0.3, 0.6):
        d = SourceData(box, grid, curve, np.full(11, sd_model**2), grid[q_idx], curve[q_idx] + shift,
                       np.full(3, sd_query**2), mb_samples=samples)
        d2, n, p = model_check(d)
        want = shift**2 * np.ones(3) @ np.linalg.solve(S, np.ones(3))
        assert d2 == pytest.approx(want, rel=0.05) and p == pytest.approx(stats.chi2.sf(d2, 3))
        weights.append(veto_weight(p))
    assert weights[0] > weights[1] > weights[2] and weights[2] < 1e-6
