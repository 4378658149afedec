"""Acquisition functions, the safe set and the safety checks."""


import numpy as np
import pytest
from scipy import stats

from mixtune.acquisition import RECOMMEND_Z, Safety, check_points, choose, propose, safe_set, theta_star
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


def test_theta_star_past_the_queries_is_judged_by_the_upper_bound_of_its_predicted_cost():
    """A model curve that falls all the way to the box's edge and one query at 0.1 that agrees
    with it: the mean follows the curve to 0.5, where nothing was measured; past the query the
    deployed theta is judged by the mean plus 1.96 times the sd it gained over the query's, which
    is lowest between the query and the edge. With no query that is the mean's minimiser."""
    falling = 2.0 - GRID[:, 0]
    d = SourceData(BOX, GRID, falling, np.full(101, 1e-4), np.array([[0.1]]), np.array([2.0 - 0.1]),
                   np.array([1e-3]))
    s = fit_surrogate("discrepancy", d)
    safety = Safety(safe_theta=(0.0,))
    safe = safe_set(GRID, s, safety, limit=1e9)
    m, v = s.predict_log(GRID)
    assert np.argmin(m) == 100  # the mean alone would deploy the edge
    sd = np.sqrt(v)
    upper = m + RECOMMEND_Z * np.where(GRID[:, 0] > 0.1, np.maximum(sd - sd[20], 0.0), 0.0)
    th = theta_star(s, safe, safety, spacing=0.005)[0]
    assert 0.1 < th < 0.45 and abs(th - GRID[np.argmin(upper), 0]) <= 0.005
    # inside a smaller safe set, the bound's minimiser there
    small = safe_set(GRID, s, safety, limit=1e9)
    small.mask[GRID[:, 0] > 0.15] = False
    assert theta_star(s, small, safety, spacing=0.005)[0] <= 0.15 + 1e-9
    bowl_s = fit_surrogate("discrepancy", SourceData(BOX, GRID, bowl(GRID), np.full(101, 1e-4), np.zeros((0, 1)),
                                                     np.zeros(0), np.zeros(0)))
    assert theta_star(bowl_s, safe_set(GRID, bowl_s, safety, limit=1e9), safety, spacing=0.005)[0] == pytest.approx(0.3, abs=1e-3)


def test_past_the_queries_theta_star_of_a_trusted_model_does_not_fall_through_the_models_rise():
    """The model's curve falls to its optimum at 0.35 and rises steeply towards the stability
    margin beyond, where the sampled models' spread is large (their variance of ``log J`` 20, as a
    few exploding models make it): the 'data' surrogate, which weighs each model point by that
    spread, carries the fall on into the rise. With the model uncontradicted, theta* past the one
    query at 0.3 is judged by the model's own curve from there on and stays before the rise."""
    x = GRID[:, 0]
    curve = np.log(10.0 - 14.0 * np.minimum(x, 0.35) + 400.0 * np.clip(x - 0.35, 0.0, None) ** 2)
    spread = np.where(x > 0.36, 20.0, 1e-2)
    d = SourceData(BOX, GRID, curve, spread, np.array([[0.3]]), np.array([np.log(5.8)]), np.array([1e-3]))
    s = fit_surrogate("data", d)
    safety = Safety(safe_theta=(0.0,))
    safe = safe_set(GRID, s, safety, limit=1e9)
    m, _ = s.predict_log(GRID)
    assert x[np.argmin(m)] > 0.4 and np.exp(np.interp(x[np.argmin(m)], x, curve)) > 6.5  # on the rise
    th = theta_star(s, safe, safety, spacing=0.005, extrapolated=False)[0]
    assert 0.3 < th < 0.38
    assert np.exp(np.interp(th, x, curve)) < 1.05 * np.exp(curve.min())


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


def test_a_rejected_model_s_safe_set_is_weighed_against_the_plant_gp_s():
    """``grow_from_plant``: with weight 1 the model's rule, with weight 0 SafeOpt's, and in between
    the weighed risks, candidate by candidate, against an independent computation."""
    from mixtune.acquisition import grow_from_plant
    from mixtune.strategies.safeopt import plant_gp, safeopt_sets

    limit, beta, alpha = np.exp(2.25), 2.0, 0.05
    guard = one_query_surrogate()  # the model's side: confident near its query at 0.1 only
    t = GRID[:, 0]
    exceed = np.clip((t - 0.25) * 4.0, 0.0, 1.0)  # the sampled models call theta > 0.26 unsafe
    safety = Safety(safe_theta=(0.0,), beta=beta, alpha=alpha)
    mask, _, _ = check_points(GRID, guard, safety, limit, exceed[None, :].repeat(20, 0))
    model = safe_set(GRID, guard, safety, limit)
    model.mask[:], model.exceed_fraction = mask, exceed
    model.mask[model.seed] = True
    # the plant has answered well below the limit at 0.2 and 0.4: its GP calls the middle safe
    gp = plant_gp(BOX, np.array([[0.2], [0.4]]), np.array([1.2, 1.0]), np.array([1e-3, 1e-3]), np.log(limit))
    sets = safeopt_sets(gp, GRID, limit, beta)
    assert sets.safe[60] and not model.mask[60]
    np.testing.assert_array_equal(grow_from_plant(model, sets, 1.0, alpha, beta).mask, model.mask)
    w0 = grow_from_plant(model, sets, 0.0, alpha, beta).mask
    expect = sets.safe.copy()
    expect[model.seed] = True
    np.testing.assert_array_equal(w0, expect)
    # in between: w * r_model + (1 - w) * r_plant <= 1, computed here from the definitions
    tail = stats.norm.sf(beta)
    m, v = guard.predict_log(GRID)
    r_model = np.maximum(exceed / alpha, stats.norm.sf((np.log(limit) - m) / np.sqrt(v)) / tail)
    pm, ps = (sets.upper + sets.lower) / 2, (sets.upper - sets.lower) / (2 * beta)
    r_plant = stats.norm.sf((np.log(limit) - pm) / ps) / tail
    masks = []
    for w in (0.0, 0.02, 0.1, 0.4, 1.0):
        got = grow_from_plant(model, sets, w, alpha, beta)
        want = w * r_model + (1 - w) * r_plant <= 1
        want[model.seed] = True
        np.testing.assert_array_equal(got.mask, want)
        assert got.veto_weight == w and got.plant is sets
        masks.append(got.mask)
    assert masks[1][60] and not masks[-1][60]  # a small weight lets the plant's evidence through
    # the guard weighed on its own: the sampled models by w, the guard by gw, each against the plant
    r_guard = stats.norm.sf((np.log(limit) - m) / np.sqrt(v)) / tail
    for w, gw in ((0.0, 1.0), (0.1, 1.0), (1.0, 1.0), (0.0, 0.3), (0.1, 0.0)):
        got = grow_from_plant(model, sets, w, alpha, beta, guard_weight=gw)
        want = (w * exceed / alpha + (1 - w) * r_plant <= 1) & (gw * r_guard + (1 - gw) * r_plant <= 1)
        want[model.seed] = True
        np.testing.assert_array_equal(got.mask, want)
    far = (r_guard > 1) & sets.safe  # where the plant GP alone would go but a whole guard would not
    assert far.any() and not grow_from_plant(model, sets, 0.0, alpha, beta, guard_weight=1.0).mask[far].any()
    np.testing.assert_array_equal(grow_from_plant(model, sets, 0.0, alpha, beta, guard_weight=0.0).mask, w0)
    with pytest.raises(MixtuneError, match="veto weight"):
        grow_from_plant(model, sets, 1.5, alpha, beta)


def test_the_knowledge_gradient_of_two_independent_candidates_has_its_closed_form():
    # min(mu1, mu2 + s Z): KG at 2 is s phi(D / s) - D Phi(-D / s), D = mu2 - mu1, s the sd of
    # the mean's move, var2 / sqrt(var2 + noise); at 1, whose mean is the smallest, the same with
    # the roles swapped
    from scipy.stats import norm

    from mixtune.acquisition import knowledge_gradient

    mu, var, noise = np.array([1.0, 1.3]), np.array([0.04, 0.25]), 0.1
    kg = knowledge_gradient(mu, np.diag(var), noise)
    d = mu[1] - mu[0]
    for i in (0, 1):
        s = var[i] / np.sqrt(var[i] + noise)
        assert kg[i] == pytest.approx(s * norm.pdf(d / s) - d * norm.cdf(-d / s), rel=1e-2, abs=1e-5)  # quadrature
    # a candidate whose answer is known (no posterior variance, uncorrelated) is worth nothing
    kg = knowledge_gradient(np.array([1.0, 1.3, 0.9]), np.diag([0.04, 0.25, 0.0]), noise)
    assert kg[2] == 0.0 and kg[0] > 0 and kg[1] > 0
    # fully correlated candidates: an answer at either moves both; the one to ask is the one
    # whose answer carries more (the larger variance), and the values match a Monte Carlo
    cov = np.array([[0.04, 0.1], [0.1, 0.25]])
    kg = knowledge_gradient(mu, cov, noise)
    z = np.random.default_rng(0).standard_normal(400_000)
    for i in (0, 1):
        move = cov[:, i] / np.sqrt(cov[i, i] + noise)
        mc = mu.min() - np.minimum(mu[0] + move[0] * z, mu[1] + move[1] * z).mean()
        assert kg[i] == pytest.approx(mc, abs=2e-3)
