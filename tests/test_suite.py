"""The suite of plant/model pairs: the generator, the framing of each pair, one pair end to end."""

import numpy as np
import pytest

from mixtune.experiments.suite import DEFAULT_STRATEGIES, FAMILIES, SuiteConfig, _one_pair, draw_pair, frame, random_plant
from mixtune.errors import MixtuneError
from mixtune.policies import ThesisIntegrator
from mixtune.problem import TuningProblem


def test_random_plants_are_stable_with_unit_gain_and_their_delay():
    rng = np.random.default_rng(0)
    for _ in range(50):
        num, den, nk = random_plant(rng)
        assert np.all(np.abs(np.roots(den)) < 0.951) and den[0] == 1.0
        assert np.isclose(num.sum() / den.sum(), 1.0) and np.all(num[:nk] == 0) and num[nk] != 0


def test_every_family_draws_its_kind_of_wrong_model_reproducibly():
    for fam in FAMILIES:
        a, b = draw_pair(fam, np.random.default_rng(3)), draw_pair(fam, np.random.default_rng(3))
        assert a == b and a.family == fam
    rng = np.random.default_rng(1)
    for _ in range(20):
        true_delay = lambda p: int(np.flatnonzero(np.asarray(p.num))[0])  # noqa: E731
        assert draw_pair("under", rng).na <= 2
        d = draw_pair("delay", rng)
        assert d.nk != true_delay(d) and d.na == 10
        right = draw_pair("right", rng)
        assert right.nk == true_delay(right) and right.na == 10
        act = draw_pair("actuator", rng)
        assert act.actuator[0] in ("saturation", "dead-zone", "cubic") and not act.exact
        assert 1.2 <= draw_pair("drift", rng).gain <= 1.5
        col = draw_pair("coloured", rng)
        assert 0.7 <= col.noise[0] <= 0.95 and col.exact and type(col.plant()).__name__ == "ColouredNoisePlant"


def test_a_framed_pair_has_its_optimum_inside_and_the_limit_crossed_at_the_edge():
    rng = np.random.default_rng(2)
    policy, spec = ThesisIntegrator(), TuningProblem().spec
    n = 0
    while n < 5:
        pair = draw_pair("right", rng)
        f = frame(pair)
        if f is None:
            continue
        n += 1
        plant = pair.plant()
        dense = np.linspace(0, f["theta_max"], 2001)
        j = plant.expected_return(policy, dense, spec)
        assert f["j_opt"] <= j.min() + 1e-9 and abs(f["theta_opt"] - dense[np.argmin(j)]) < 2e-3
        assert f["j_opt"] <= 0.95 * j[0] and np.isclose(f["limit"], 2 * j[0])
        if f["theta_max"] < 1.0:  # the box reaches where the cost is 10 x the open loop's
            assert j[-1] >= 9.9 * j[0]


def test_one_pair_end_to_end():
    out = _one_pair((SuiteConfig(n_mc=50), 0, "right", np.random.default_rng(0).bit_generator.seed_seq))
    assert set(out["strategies"]) == set(DEFAULT_STRATEGIES) and out["exact"]
    for s in out["strategies"].values():
        assert s["regret"] >= -1e-9 and 0 <= s["theta_star"] <= out["theta_max"]
    assert out["strategies"]["auto"]["queries_over_limit"] == 0
    with pytest.raises(MixtuneError, match="unknown families"):
        SuiteConfig(families=("tanks",)).check()


def test_fewer_pairs_than_families_summarise_the_families_drawn(tmp_path):
    from mixtune.experiments.suite import run_suite

    r = run_suite(SuiteConfig(pairs=2, n_mc=20, strategies=("model-free",)), tmp_path / "s")
    assert list(r["summary"]) == ["right", "under", "all"] and r["summary"]["all"]["model-free"]["n"] == 2
    assert (tmp_path / "s" / "suite.png").is_file()
