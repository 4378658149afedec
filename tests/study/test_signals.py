"""The rig's own signals: an operating point (offsets) at the edge of the study, raw units outside."""

import numpy as np
import pytest

from mixtune.plants import make_plant
from mixtune.study import Study, parse_config
from mixtune.study.study import answer

from .conftest import config_dict


def _drive(path, config, offsets, seed=3):
    """Answer every ask with the prototype (which lives in deviations), telling raw signals."""
    u0, y0 = offsets
    plant = make_plant("prototype", random_state=seed)
    asks = []
    with Study.create(path, config, seed=seed) as study:
        while True:
            try:
                exp = study.ask()
            except Exception:  # noqa: BLE001 - BudgetExhaustedError ends the study
                break
            asks.append(exp)
            dev = exp if exp.kind == "query" else exp.__class__(exp.kind, exp.n_samples, u=exp.u - u0, id=exp.id)
            if exp.kind == "query":
                dev = exp.__class__(exp.kind, exp.n_samples, theta=exp.theta, reference=exp.reference - y0, id=exp.id)
            u, y = answer(dev, plant, study.strategy.problem.policy)
            rec = study.tell(exp.id, u + u0, y + y0)
        return asks, rec, study.status()


def test_a_rig_at_an_operating_point_gets_the_same_study_in_its_own_units(tmp_path):
    plain = parse_config(config_dict({("model", "n_mc"): 50}))
    rig = parse_config(config_dict({("model", "n_mc"): 50, ("signals", "u_offset"): 2.0, ("signals", "y_offset"): 0.5,
                                    ("task", "reference"): 1.5, ("signals", "u_unit"): "V", ("signals", "y_unit"): "m"}))
    a_asks, a_rec, a_status = _drive(tmp_path / "a.db", plain, (0.0, 0.0))
    b_asks, b_rec, b_status = _drive(tmp_path / "b.db", rig, (2.0, 0.5))
    assert [e.kind for e in a_asks] == [e.kind for e in b_asks] and len(a_asks) >= 3
    for a, b in zip(a_asks, b_asks):
        if a.kind == "identify":  # the asked input is around the operating point, in volts
            np.testing.assert_allclose(b.u, a.u + 2.0, rtol=0, atol=1e-12)
        else:
            np.testing.assert_allclose(b.theta, a.theta, rtol=1e-5)  # the first one is theta* of the model
            np.testing.assert_allclose(b.reference, a.reference + 0.5, rtol=0, atol=1e-12)
    # (u + 2) - 2 is u to the last bit or two: the fits see records equal to ~1e-16, and the bounded
    # minimisation behind theta* (tolerance 1e-4 of the grid spacing) moves by far less than that
    np.testing.assert_allclose(b_rec.theta_star, a_rec.theta_star, rtol=1e-5)
    assert abs(b_rec.predicted_cost / a_rec.predicted_cost - 1) < 1e-6
    assert b_status["theta_star"] == b_rec.theta_star.tolist()
    with Study.open(tmp_path / "b.db") as study:  # the store holds what the rig measured
        first = study.store.experiments()[0]
        assert abs(np.mean(first.u) - 2.0) < 0.5 and study.history()[0].u.mean() < 0.5


def test_a_reference_profile_is_the_query_s_reference(tmp_path):
    import pytest

    from mixtune.errors import MixtuneError

    ramp = [min(1.0, t / 10) for t in range(50)]  # a ramp to the set point in 10 samples
    cfg = parse_config(config_dict({("model", "n_mc"): 50, ("task", "reference"): ramp, ("signals", "y_offset"): 0.5}))
    np.testing.assert_allclose(cfg.problem().reference_signal(), np.asarray(ramp) - 0.5)
    with Study.create(tmp_path / "s.db", cfg, seed=0) as study:
        e = study.ask()
        study.tell(e.id, e.u, make_plant("prototype", random_state=0).identify(e.u) + 0.5)
        q = study.ask()
        assert q.kind == "query"
        np.testing.assert_allclose(q.reference, ramp)  # raw units, as the rig follows it
    with pytest.raises(MixtuneError, match="reference has 49 values but a query holds L = 50"):
        parse_config(config_dict({("task", "reference"): ramp[:-1]}))


def _identified(config, seed=0):
    """The config's strategy and a history of one identification record of the prototype."""
    from mixtune.asktell import Record

    strategy = config.strategy_object(seed)
    exp = strategy.propose((), 0, config.budget.n_tot)
    y = make_plant("prototype", random_state=seed).identify(exp.u)
    return strategy, (Record(1, "identify", exp.n_samples, exp.u, y),)


def test_output_limits_keep_the_safe_set_to_thetas_whose_models_stay_inside(tmp_path):
    """On the prototype the output's peak grows with theta (0.49 at 0.12, 1.1 at 0.16): with
    output_high = 0.6 the safe set loses the thetas whose sampled models leave it, which the cost
    limit alone admits, and every theta it keeps has at most alpha of the models outside."""
    from mixtune.closed_loop import simulate

    base = {("model", "n_mc"): 100, ("strategy", "n_identify"): 100}
    free = parse_config(config_dict(base))
    capped = parse_config(config_dict({**base, ("safety", "output_low"): -0.25, ("safety", "output_high"): 0.6,
                                       ("signals", "y_offset"): 0.0}))
    assert capped.problem().output_limits == (-0.25, 0.6)
    s_free, h = _identified(free)
    s_cap, _ = _identified(capped)
    a, b = s_free.state(h).safe, s_cap.state(h).safe
    assert a.outside_fraction is None and b.outside_fraction is not None
    np.testing.assert_array_equal(a.theta, b.theta)
    assert np.all(b.mask <= a.mask) and b.mask.sum() < a.mask.sum()
    keep = b.mask & (b.theta[:, 0] > 0)
    assert np.all(b.outside_fraction[keep] <= capped.safety.alpha)
    # the sampled models' count agrees with simulating them by hand at the largest safe theta
    ev = s_cap.model_evidence(h)
    top = b.theta[keep].max(axis=0, keepdims=True)
    num, den = ev.samples.input_polynomials()
    y = simulate(num, den, s_cap.problem.policy, top, 50, 1.0).y
    by_hand = np.mean((y.max(axis=-1) > 0.6) | (y.min(axis=-1) < -0.25))
    assert abs(ev.cost_at(top).outside_fraction[0] - by_hand) < 1e-12
    assert 0.1 < top[0, 0] < 0.16  # where the prototype's peak crosses 0.6


def test_a_told_query_reports_samples_outside_the_output_limits(tmp_path):
    cfg = parse_config(config_dict({("model", "n_mc"): 50, ("safety", "output_high"): 0.3,
                                    ("safety", "output_low"): -5.0}))
    plant = make_plant("prototype", random_state=0)
    with Study.create(tmp_path / "s.db", cfg, seed=0) as study:
        e = study.ask()
        study.tell(e.id, e.u, plant.identify(e.u))
        q = study.ask()
        u, y = answer(q, plant, study.strategy.problem.policy)
        y = y.copy()
        y[10:13] = 0.45  # the plant went over the limit in three samples
        study.tell(q.id, u, y)
        n_out = int(np.count_nonzero(y > 0.3))
        assert study.output_outside(q.id) == n_out >= 3
        assert f"in {n_out} of 50 samples" in study.output_note(q.id)
        rows = {r["id"]: r for r in study.status()["experiments"]}
        assert rows[q.id]["output_outside"] == n_out and rows[e.id]["output_outside"] == np.count_nonzero(
            study.store.get(e.id).y > 0.3)


def test_identification_bounds_and_amplitude_in_raw_units(tmp_path):
    from mixtune.errors import MixtuneError

    cfg = parse_config(config_dict({("model", "n_mc"): 50, ("signals", "u_offset"): 2.0,
                                    ("identification", "input"): "prbs", ("identification", "amplitude"): 3.0,
                                    ("identification", "low"): -2.0, ("identification", "high"): 4.0}))
    with Study.create(tmp_path / "s.db", cfg, seed=0) as study:
        u = study.ask().u
    assert set(np.round(u, 12)) == {-1.0, 4.0}  # 2 - 3 = -1 is inside; 2 + 3 = 5 is clipped to 4
    plain = parse_config(config_dict({("model", "input_std"): 0.3, ("identification", "amplitude"): None}))
    assert plain.problem().identification_input.amplitude == 0.3
    for changes, match in [({("identification", "low"): 2.5, ("signals", "u_offset"): 2.0}, "u_offset = 2.0"),
                           ({("safety", "output_high"): -0.1}, "output_high = -0.1"),
                           ({("model", "input_std"): 0.3}, "say different things"),
                           ({("model", "input_std"): 0.3, ("identification", "input"): "multisine",
                             ("identification", "amplitude"): None}, "give \\[identification\\] amplitude")]:
        with pytest.raises(MixtuneError, match=match):
            parse_config(config_dict(changes))


def test_an_input_weight_is_in_the_query_s_cost(tmp_path):
    """u_weight enters the model-free estimate of a told query, in deviations from u_offset."""
    from mixtune.estimate import model_free_estimate

    cfg = parse_config(config_dict({("model", "n_mc"): 50, ("task", "u_weight"): 2.0, ("signals", "u_offset"): 1.0}))
    spec = cfg.problem().spec
    assert spec.u_weight == 2.0
    plant = make_plant("prototype", random_state=0)
    with Study.create(tmp_path / "s.db", cfg, seed=0) as study:
        e = study.ask()
        study.tell(e.id, e.u, plant.identify(e.u - 1.0))
        q = study.ask()
        u, y = answer(q, plant, study.strategy.problem.policy)
        study.tell(q.id, u + 1.0, y)
        rec = study.history()[-1]
        mf = study.strategy.model_free(study.history())[-1]
    want = model_free_estimate((y - 1.0) ** 2 + 2.0 * u**2, spec).mean
    assert abs(mf.mean - want) < 1e-12 and np.abs(rec.u - u).max() < 1e-12 and np.any(u != 0)
