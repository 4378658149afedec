"""Acquisition functions, the safe set and the safety checks."""


import numpy as np
import pytest
from scipy import stats

from mixtune.acquisition import Safety, check_points, choose, propose, safe_set
from mixtune.errors import MixtuneError
from mixtune.surrogates import SourceData, fit_surrogate

BOX = np.array([[0.0, 0.5]])
GRID = np.linspace(0.0, 0.5, 101)[:, None]


def bowl(th):
    return 2.0 + 30.0 * (np.asarray(th)[:, 0] - 0.3) ** 2


def one_query_surrogate():
    """A flat model curve and one query at 0.1 that agrees with it: the spread grows away from 0.1."""
    d = SourceData(BOX, GRID, np.full(101, 2.0), np.full(101, 1e-4), np.array([[0.1]]), np.array([2.0]),
                   np.array([1e-3]))
    return fit_surrogate("discrepancy", d)


def test_acquisitions_pick_the_closed_form_optimum_of_a_toy_posterior():
    # no query: the posterior is the model curve with a constant spread, so every acquisition
    # (and theta*) is the minimiser of the curve, theta = 0.3
    s = fit_surrogate("discrepancy", SourceData(BOX, GRID, bowl(GRID), np.full(101, 1e-4), np.zeros((0, 1)),
                                                np.zeros(0), np.zeros(0)))
    for kind in ("lcb", "logei"):
        assert propose(s, GRID, kind=kind, best_log=2.5)[0] == pytest.approx(0.3)
    assert choose(s, GRID)[0] == pytest.approx(0.3)
    # a flat mean and a spread that grows away from the query: LCB and EI against their formulas
    s = one_query_surrogate()
    m, v = s.predict_log(GRID)
    sd = np.sqrt(v)
    assert propose(s, GRID, kind="lcb", beta=2.0)[0] == GRID[np.argmin(m - 2.0 * sd), 0]
    best = 1.9
    z = (best - m) / sd
    ei = (best - m) * stats.norm.cdf(z) + sd * stats.norm.pdf(z)
    assert propose(s, GRID, kind="logei", best_log=best)[0] == GRID[np.argmax(ei), 0]
    # restricted to a mask, the choice stays inside it
    mask = GRID[:, 0] < 0.2
    assert propose(s, GRID, mask, kind="lcb")[0] < 0.2


def test_the_model_density_proposal_draws_inversely_to_the_model_cost():
    s = one_query_surrogate()
    cand = np.array([[0.0], [0.1], [0.2], [0.3]])
    cost = np.array([1.0, 2.0, 4.0, 8.0])
    rng = np.random.default_rng(0)
    draws = np.array([propose(s, cand, kind="model-density", rng=rng, mb_mean=cost, explore=0.2)[0]
                      for _ in range(8000)])
    w = 1 / cost
    p = 0.8 * w / w.sum() + 0.2 / 4
    freq = np.array([(draws == c).mean() for c in cand[:, 0]])
    assert np.all(np.abs(freq - p) <= 4 * np.sqrt(p * (1 - p) / 8000)), (freq, p)


def test_safe_set_rules():
    s = one_query_surrogate()
    safety = Safety(safe_theta=(0.0,), beta=2.0)
    ss = safe_set(GRID, s, safety, limit=np.exp(2.25))  # learned spread 0.15: 2 + 2 x 0.15 > 2.25 far away
    m, v = s.predict_log(GRID)
    np.testing.assert_array_equal(ss.mask, (m + 2 * np.sqrt(v) < 2.25) | (GRID[:, 0] == 0.0))
    assert ss.mask[20] and not ss.mask[-1]  # confirmed at 0.1; far away the prior spread rules it out
    with pytest.raises(MixtuneError, match="must be a point of Theta"):
        Safety(safe_theta=(0.7,)).theta0(BOX)
    with pytest.raises(MixtuneError, match="limit_factor"):
        Safety(limit_factor=1.0)
    with pytest.raises(MixtuneError, match="safe set is empty"):
        propose(s, GRID, np.zeros(101, bool))


def test_a_refined_point_that_fails_the_safety_checks_is_refused():
    from mixtune.acquisition import refine_safely

    s = one_query_surrogate()
    safe = safe_set(GRID, s, Safety(safe_theta=(0.1,)), 1e3)
    th = refine_safely(s, s, safe, Safety(safe_theta=(0.1,)), kind="lcb", best_log=2.0)
    assert th is not None and check_points(th, s, Safety(), 1e3)[0][0]
    # every sampled model over the limit at every refined point: nothing passes
    assert refine_safely(s, s, safe, Safety(), returns_at=lambda t: np.full((10, len(t)), 1e9), kind="lcb",
                         best_log=2.0) is None
