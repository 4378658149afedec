"""The rig's own signals: an operating point (offsets) at the edge of the study, raw units outside."""

import numpy as np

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
